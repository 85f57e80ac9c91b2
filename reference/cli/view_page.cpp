#include "cli/view_page.hpp"

namespace afg::cli {

// Cameras follow the runner's convention: camera-to-world [R | t], camera x right, y down, z forward; a frustum's
// corners are ((u − W/2)/f·d, (v − H/2)/f·d, d) for the image corners (u, v), f from focal.txt (W where 0).
std::string_view view_page_template() {
  static constexpr std::string_view page = R"AFGPAGE(<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>afg run</title>
<style>
html, body { margin: 0; height: 100%; background: #14161a; color: #d8dade; font: 13px system-ui, sans-serif; }
#app { display: flex; flex-direction: column; height: 100%; }
#info { padding: 6px 10px; line-height: 1.5; }
#info b { color: #fff; }
#view { flex: 1; position: relative; min-height: 240px; overflow: hidden; }
#view canvas { display: block; }
#legend3d { position: absolute; left: 10px; bottom: 8px; pointer-events: none; }
#plot { display: block; width: 100%; height: 150px; background: #1b1e23; cursor: pointer; }
#panel { display: flex; flex-wrap: wrap; gap: 14px; align-items: center; padding: 6px 10px; }
#slider { width: min(60vw, 900px); }
.sw { display: inline-block; width: 14px; height: 3px; vertical-align: middle; margin: 0 4px 0 8px; }
</style>
</head>
<body>
<div id="app">
  <div id="info"></div>
  <div id="view"><div id="legend3d"></div></div>
  <canvas id="plot"></canvas>
  <div id="panel">
    <label>frame <input id="slider" type="range" min="0" max="0" step="1" value="0"></label>
    <span id="frame-label"></span>
    <span>colour
      <label><input type="radio" name="colour" value="image" checked> image</label>
      <label><input type="radio" name="colour" value="confidence" id="conf-radio"> confidence</label></span>
    <label>point size <input id="psize" type="range" min="-2" max="2" step="0.25" value="0"></label>
    <span id="conf-legend"></span>
  </div>
</div>
<script>/*AFG_THREE_JS*/</script>
<script id="afg-data" type="application/json">/*AFG_DATA*/</script>
<script>
"use strict";
(function () {
  const D = JSON.parse(document.getElementById("afg-data").textContent);
  const bytes = (b64) => { const s = atob(b64), u = new Uint8Array(s.length); for (let i = 0; i < s.length; ++i) u[i] = s.charCodeAt(i); return u; };
  const f32 = (b64) => { const u = bytes(b64); return new Float32Array(u.buffer, 0, u.length >> 2); };
  const N = D.frames, W = D.image_size[0], H = D.image_size[1];
  const poses = f32(D.poses), focal = f32(D.focal), alpha = f32(D.alpha), beta = f32(D.beta), betaStd = f32(D.beta_std);
  const xyz = f32(D.xyz), rgb = bytes(D.rgb), conf = f32(D.conf), gt = f32(D.gt_xyz);
  const nPts = xyz.length / 3;
  const fmt = (n) => n.toLocaleString("en-US");
  const esc = (s) => String(s).replace(/[&<>"]/g, (c) => ({"&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;"}[c]));

  // Camera-to-world of frame i applied to a camera-frame point.
  const toWorld = (i, x, y, z) => { const p = poses, o = 12 * i;
    return new THREE.Vector3(p[o] * x + p[o + 1] * y + p[o + 2] * z + p[o + 3], p[o + 4] * x + p[o + 5] * y + p[o + 6] * z + p[o + 7],
                             p[o + 8] * x + p[o + 9] * y + p[o + 10] * z + p[o + 11]); };
  const centre = (i) => toWorld(i, 0, 0, 0);

  // A robust extent of the scene: the median of points and camera centres, and the 90th percentile distance to it.
  const sample = [];
  for (let i = 0, step = Math.max(1, Math.floor(nPts / 20000)); i < nPts; i += step) sample.push([xyz[3 * i], xyz[3 * i + 1], xyz[3 * i + 2]]);
  for (let i = 0; i < N; ++i) { const c = centre(i); sample.push([c.x, c.y, c.z]); }
  const median = (k) => { const s = Float64Array.from(sample, (p) => p[k]).sort(); return s.length ? s[s.length >> 1] : 0; };
  const mid = new THREE.Vector3(median(0), median(1), median(2));
  const dist = Float64Array.from(sample, (p) => Math.hypot(p[0] - mid.x, p[1] - mid.y, p[2] - mid.z)).sort();
  let R = dist.length ? dist[Math.floor(0.9 * (dist.length - 1))] : 1;
  if (!(R > 1e-9) || !isFinite(R)) R = 1;

  const view = document.getElementById("view");
  const renderer = new THREE.WebGLRenderer({antialias: true, preserveDrawingBuffer: true});
  renderer.setPixelRatio(window.devicePixelRatio || 1);
  view.insertBefore(renderer.domElement, view.firstChild);
  const scene = new THREE.Scene();
  scene.background = new THREE.Color(0x14161a);
  const camera = new THREE.PerspectiveCamera(60, 1, R * 1e-3, R * 1e3);

  // The cloud: one colour buffer, filled from the image colours or the confidence map.
  const cloudGeom = new THREE.BufferGeometry();
  cloudGeom.setAttribute("position", new THREE.BufferAttribute(xyz, 3));
  const colour = new THREE.BufferAttribute(new Uint8Array(rgb), 3, true);
  cloudGeom.setAttribute("color", colour);
  const baseSize = R * 0.006;
  const cloudMat = new THREE.PointsMaterial({size: baseSize, vertexColors: THREE.VertexColors, sizeAttenuation: true});
  if (nPts > 0) scene.add(new THREE.Points(cloudGeom, cloudMat));

  // Confidence colours: log confidence between its 2nd and 98th percentiles on a viridis ramp.
  const ramp = [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]];
  let confRgb = null, confRange = null;
  if (conf.length === nPts && nPts > 0) {
    const logc = Float32Array.from(conf, (c) => Math.log(Math.max(c, 1e-12)));
    const s = Float32Array.from(logc).sort();
    const lo = s[Math.floor(0.02 * (s.length - 1))], hi = s[Math.floor(0.98 * (s.length - 1))];
    confRange = [Math.exp(lo), Math.exp(hi)];
    confRgb = new Uint8Array(3 * nPts);
    for (let i = 0; i < nPts; ++i) {
      const t = hi > lo ? Math.min(1, Math.max(0, (logc[i] - lo) / (hi - lo))) : 0.5;
      const x = t * (ramp.length - 1), k = Math.min(ramp.length - 2, Math.floor(x)), f = x - k;
      for (let c = 0; c < 3; ++c) confRgb[3 * i + c] = Math.round(ramp[k][c] * (1 - f) + ramp[k + 1][c] * f);
    }
  }

  // Frusta: every k-th camera (at most about 300 drawn) and the highlighted one; their depth twice the median step
  // between cameras, within 1.5 % to 5 % of the scene's extent.
  const steps = Float64Array.from({length: Math.max(0, N - 1)}, (_, i) => centre(i + 1).distanceTo(centre(i))).sort();
  const frustumScale = Math.max(0.015 * R, Math.min(0.05 * R, steps.length ? 2 * steps[steps.length >> 1] : Infinity));
  const frustum = (i, d, out, local) => {
    const f = focal[i] > 0 ? focal[i] : W;
    const at = local ? (x, y, z) => new THREE.Vector3(x, y, z) : (x, y, z) => toWorld(i, x, y, z);
    const o = at(0, 0, 0), c = [[0, 0], [W, 0], [W, H], [0, H]].map(([u, v]) => at((u - W / 2) / f * d, (v - H / 2) / f * d, d));
    for (let k = 0; k < 4; ++k) out.push(o, c[k], c[k], c[(k + 1) % 4]);
    out.push(at(-W / 8 / f * d, -H / 2 / f * d, d), at(0, -(H / 2 + W / 8) / f * d, d));  // a tick on the top edge:
    out.push(at(0, -(H / 2 + W / 8) / f * d, d), at(W / 8 / f * d, -H / 2 / f * d, d));   // which way is up
    return out;
  };
  const every = Math.max(1, Math.ceil(N / 300));
  const all = [];
  for (let i = 0; i < N; i += every) frustum(i, frustumScale, all, false);
  if (all.length) scene.add(new THREE.LineSegments(new THREE.BufferGeometry().setFromPoints(all),
                                                   new THREE.LineBasicMaterial({color: 0x8a93a6})));
  const line = (pts, color) => new THREE.Line(new THREE.BufferGeometry().setFromPoints(pts), new THREE.LineBasicMaterial({color}));
  if (N > 1) scene.add(line(Array.from({length: N}, (_, i) => centre(i)), 0xff9a3c));
  const gtPts = [];
  for (let i = 0; i + 2 < gt.length; i += 3) gtPts.push(new THREE.Vector3(gt[i], gt[i + 1], gt[i + 2]));
  if (gtPts.length > 1) scene.add(line(gtPts, 0x4cd97b));

  const highlight = new THREE.Group();
  highlight.matrixAutoUpdate = false;
  highlight.add(new THREE.LineSegments(new THREE.BufferGeometry().setFromPoints(frustum(0, frustumScale * 1.6, [], true)),
                                       new THREE.LineBasicMaterial({color: 0xff3b3b})));
  highlight.add(new THREE.Mesh(new THREE.SphereBufferGeometry(frustumScale * 0.12, 12, 8), new THREE.MeshBasicMaterial({color: 0xff3b3b})));
  highlight.visible = N > 0;
  scene.add(highlight);

  // The first view: from behind and above the first camera, looking at the middle of the scene, its "up" the
  // camera's (without cameras: from outside the scene).
  const c0 = N ? centre(0) : mid.clone().add(new THREE.Vector3(0, 0, -2 * R));
  const down = N ? toWorld(0, 0, 1, 0).sub(c0).normalize() : new THREE.Vector3(0, 1, 0);
  const toMid = mid.clone().sub(c0), d = Math.max(toMid.length(), 0.5 * R);
  camera.up.copy(down).negate();
  camera.position.copy(c0).addScaledVector(toMid.normalize(), -0.2 * d).addScaledVector(down, -0.12 * d);
  const controls = new THREE.OrbitControls(camera, renderer.domElement);
  const camMid = new THREE.Vector3();
  for (let i = 0; i < N; ++i) camMid.add(centre(i));
  controls.target.copy(N ? mid.clone().lerp(camMid.divideScalar(N), 0.35) : mid);
  controls.update();
  const render = () => renderer.render(scene, camera);
  controls.addEventListener("change", render);

  // The α / β̄ plot with the current frame's marker.
  const plot = document.getElementById("plot");
  const state = {frame: 0, markerFrame: -1, colour: "image"};
  let ymax = 0;
  for (let i = 0; i < N; ++i) ymax = Math.max(ymax, alpha[i], beta[i] + (betaStd[i] || 0));
  ymax = ymax > 0 && isFinite(ymax) ? ymax * 1.05 : 1;
  const drawPlot = () => {
    const dpr = window.devicePixelRatio || 1, w = plot.clientWidth, h = plot.clientHeight;
    plot.width = Math.round(w * dpr), plot.height = Math.round(h * dpr);
    const g = plot.getContext("2d");
    g.setTransform(dpr, 0, 0, dpr, 0, 0);
    g.clearRect(0, 0, w, h);
    const L = 44, Rm = 12, T = 18, B = 22, pw = w - L - Rm, ph = h - T - B;
    const X = (i) => L + (N > 1 ? i / (N - 1) : 0.5) * pw, Y = (v) => T + ph * (1 - v / ymax);
    g.strokeStyle = "#3a3f48"; g.fillStyle = "#9aa0aa"; g.font = "11px system-ui, sans-serif"; g.lineWidth = 1;
    g.strokeRect(L, T, pw, ph);
    g.textAlign = "right"; g.textBaseline = "middle";
    for (const v of [0, ymax / 2, ymax]) { g.fillText(v.toPrecision(2), L - 4, Y(v)); }
    g.textAlign = "center"; g.textBaseline = "top";
    for (const i of [0, Math.floor((N - 1) / 2), N - 1]) if (i >= 0) g.fillText(String(i), X(i), T + ph + 4);
    if (N === 0) return;
    g.fillStyle = "rgba(255, 179, 71, 0.18)";
    g.beginPath();
    for (let i = 0; i < N; ++i) g.lineTo(X(i), Y(beta[i] + betaStd[i]));
    for (let i = N - 1; i >= 0; --i) g.lineTo(X(i), Y(Math.max(0, beta[i] - betaStd[i])));
    g.fill();
    const curve = (v, color) => { g.strokeStyle = color; g.lineWidth = 1.5; g.beginPath(); for (let i = 0; i < N; ++i) g.lineTo(X(i), Y(v[i])); g.stroke(); };
    curve(beta, "#ffb347");
    curve(alpha, "#5aa9ff");
    const i = state.frame;
    g.strokeStyle = "#ff3b3b"; g.lineWidth = 1;
    g.beginPath(); g.moveTo(X(i), T); g.lineTo(X(i), T + ph); g.stroke();
    for (const [v, color] of [[alpha, "#5aa9ff"], [beta, "#ffb347"]]) {
      g.fillStyle = color; g.beginPath(); g.arc(X(i), Y(v[i]), 4, 0, 2 * Math.PI); g.fill();
    }
    g.textAlign = "left"; g.textBaseline = "top";
    g.fillStyle = "#5aa9ff"; g.fillText("α (state gate)", L + 6, 3);
    g.fillStyle = "#ffb347"; g.fillText("β̄ ± std (memory gate)", L + 100, 3);
    state.markerFrame = i;
  };

  const slider = document.getElementById("slider"), label = document.getElementById("frame-label");
  slider.max = String(Math.max(0, N - 1));
  slider.disabled = N === 0;
  const setFrame = (i) => {
    if (N === 0) return;
    i = Math.max(0, Math.min(N - 1, Math.round(i)));
    state.frame = i;
    slider.value = String(i);
    const p = poses, o = 12 * i;
    highlight.matrix.set(p[o], p[o + 1], p[o + 2], p[o + 3], p[o + 4], p[o + 5], p[o + 6], p[o + 7],
                         p[o + 8], p[o + 9], p[o + 10], p[o + 11], 0, 0, 0, 1);
    scene.updateMatrixWorld(true);
    label.textContent = "frame " + i + " of " + N + ":  α = " + alpha[i].toFixed(4) + ",  β̄ = " + beta[i].toFixed(4);
    document.body.dataset.frame = String(i);
    drawPlot();
    render();
  };
  slider.addEventListener("input", () => setFrame(Number(slider.value)));
  plot.addEventListener("click", (e) => {
    const r = plot.getBoundingClientRect(), pw = r.width - 56;
    if (N > 1) setFrame((e.clientX - r.left - 44) / pw * (N - 1));
  });
  window.addEventListener("keydown", (e) => {  // the slider and the other inputs handle their own keys
    if (e.target instanceof HTMLInputElement) return;
    if (e.key === "ArrowRight" || e.key === "ArrowLeft") setFrame(state.frame + (e.key === "ArrowRight" ? 1 : -1));
  });

  const confRadio = document.getElementById("conf-radio"), confLegend = document.getElementById("conf-legend");
  if (!confRgb) { confRadio.disabled = true; confRadio.parentElement.title = "points.ply carries no confidence"; }
  const setColour = (mode) => {
    state.colour = mode === "confidence" && confRgb ? "confidence" : "image";
    colour.array.set(state.colour === "confidence" ? confRgb : rgb);
    colour.needsUpdate = true;
    confLegend.textContent = state.colour === "confidence"
        ? "confidence " + confRange[0].toPrecision(3) + " (purple) … " + confRange[1].toPrecision(3) + " (yellow), log scale" : "";
    render();
  };
  for (const r of document.querySelectorAll("input[name=colour]")) r.addEventListener("change", () => setColour(r.value));
  document.getElementById("psize").addEventListener("input", (e) => { cloudMat.size = baseSize * Math.pow(2, Number(e.target.value)); render(); });

  const cloudText = !D.has_cloud ? "no point cloud (the run wrote no points.ply)"
      : nPts === D.points_total ? "all " + fmt(nPts) + " points of points.ply"
      : "showing " + fmt(nPts) + " of " + fmt(D.points_total) + " points of points.ply (evenly decimated; afg view --max-points sets the cap)";
  document.getElementById("info").innerHTML =
      "<b>" + esc(D.rule) + "</b> · " + esc(D.model) + " · " + esc(D.input) + " · " + fmt(N) + " frames, " + W + "×" + H +
      "<br><span id=\"cloud-count\">" + esc(cloudText) + "</span>" + (D.gt_note ? " · " + esc(D.gt_note) : "") +
      (every > 1 ? " · every " + every + "th camera drawn" : "");
  document.getElementById("legend3d").innerHTML =
      "<span class=\"sw\" style=\"background:#ff9a3c\"></span>estimated trajectory" +
      (gtPts.length > 1 ? "<span class=\"sw\" style=\"background:#4cd97b\"></span>ground truth" : "") +
      "<span class=\"sw\" style=\"background:#8a93a6\"></span>cameras<span class=\"sw\" style=\"background:#ff3b3b\"></span>current frame" +
      " · drag: orbit, right-drag: pan, wheel: zoom, ←/→: frame";

  const resize = () => {
    const w = view.clientWidth, h = view.clientHeight;
    renderer.setSize(w, h);
    camera.aspect = w / Math.max(1, h);
    camera.updateProjectionMatrix();
    drawPlot();
    render();
  };
  window.addEventListener("resize", resize);
  resize();
  setFrame(0);
  window.afgView = {state, setFrame, setColour, highlight, scene, camera, renderer,
                    pointsShown: nPts, pointsTotal: D.points_total, frames: N, ready: true};
})();
</script>
</body>
</html>
)AFGPAGE";
  return page;
}

}  // namespace afg::cli
