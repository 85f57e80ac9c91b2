#!/usr/bin/env bash
# Disk full during `afg run`, simulated with a file-size limit (ulimit -f, SIGXFSZ ignored, so write() fails with
# EFBIG as on a full disk): the run must exit 1 with one line naming the file it could not write, and the outputs
# written so far must stay valid: no partial line at the end of any text output, as many poses as gates.csv rows,
# summary.json present and recording the error, points.ply either absent or consistent with its header.
#   tests/hardening/disk_full.sh path/to/afg
set -uo pipefail
afg=$1
tmp=$(mktemp -d "${TMPDIR:-/tmp}/afg_disk_full.XXXXXX")
trap 'rm -rf "$tmp"' EXIT
fails=0

# limit_kb: 20 fills up mid-run (per-frame files), 200 at the end (points.ply, gates.svg, summary.json).
for limit_kb in 20 200; do
  out=$tmp/run_$limit_kb
  (trap '' XFSZ; ulimit -f "$limit_kb"; exec "$afg" run --random tiny --input "synthetic:room,frames=300,size=64x48" \
     --size 64 --rule afg-pose --quiet --no-depth --out "$out") >"$tmp/stdout" 2>"$tmp/stderr"
  rc=$?
  python3 - "$out" "$rc" "$tmp/stderr" "$limit_kb" <<'PY' || fails=$((fails + 1))
import json, os, re, sys
out, rc, err, limit = sys.argv[1], int(sys.argv[2]), open(sys.argv[3]).read(), sys.argv[4]
problems = []
if rc != 1: problems.append("exit %d (want 1)" % rc)
if len(err.splitlines()) != 1 or out not in err: problems.append("want one stderr line naming a file under the output folder")
for name in ("trajectory.txt", "poses_kitti.txt", "focal.txt", "gates.csv", "groundtruth.txt"):
    p = os.path.join(out, name)
    if os.path.exists(p):
        data = open(p, "rb").read()
        if data and not data.endswith(b"\n"): problems.append(name + " ends with a partial line")
def rows(name, keep):
    p = os.path.join(out, name)
    return sum(1 for l in open(p) if keep(l)) if os.path.exists(p) else None
poses = rows("trajectory.txt", lambda l: not l.startswith("#"))
gates = rows("gates.csv", lambda l: l[:1].isdigit())
if poses != gates: problems.append("trajectory.txt has %s poses, gates.csv %s rows" % (poses, gates))
try:
    s = json.load(open(os.path.join(out, "summary.json")))
    if not s.get("error"): problems.append("summary.json does not record the error")
except Exception as e:
    problems.append("summary.json unreadable: %s" % e)
p = os.path.join(out, "points.ply")
if os.path.exists(p):
    ply = open(p, "rb").read()
    m = re.search(rb"element vertex (\d+)", ply[:512])
    end = ply.find(b"end_header\n")
    record = 19 if b"property float confidence" in ply[:max(end, 0)] else 15
    if not m or end < 0 or len(ply) != end + 11 + record * int(m.group(1)):
        problems.append("points.ply is cut (%d bytes; header %s)" % (len(ply), m.group(1).decode() if m else "missing"))
tag = "disk full at %s KiB" % limit
if problems:
    print("FAIL %s: %s\n    stderr: %s" % (tag, "; ".join(problems), err.strip()), file=sys.stderr); sys.exit(1)
print("ok   %s: %s" % (tag, err.strip()))
PY
done
[ "$fails" -eq 0 ]
