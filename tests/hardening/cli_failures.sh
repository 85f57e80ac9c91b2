#!/usr/bin/env bash
# Failure behaviour of the `afg` binary on malformed input: every command that reads a model folder, an inputs file
# or a sequence exits with status 1 (never a signal, never a hang: ctest's TIMEOUT) and prints exactly one line on
# stderr that names the file at fault; an unwritable output path is reported the same way. A block that cannot run
# here says why ("skip ...") and the script then exits 77 (ctest: skipped), unless a check failed (exit 1).
#   tests/hardening/cli_failures.sh path/to/afg tests/data
set -uo pipefail
afg=$1 data=$2
tmp=$(mktemp -d "${TMPDIR:-/tmp}/afg_cli_failures.XXXXXX")
cleanup() {
  chattr -i "$tmp/ro" 2>/dev/null
  umount "$tmp/ro" 2>/dev/null
  rm -rf "$tmp"
}
trap cleanup EXIT
fails=0 checks=0 skips=0
skip() {
  echo "skip $1"
  skips=$((skips + 1))
}

# expect_failure NAME NEEDLE CMD...: status 1, one stderr line, containing NEEDLE (the file name).
# expect_usage_failure NAME NEEDLE CMD...: status 2 (CLI11 usage error), the first stderr line names NEEDLE.
expect_failure() { check_failure 1 1 "$@"; }
expect_usage_failure() { check_failure 2 0 "$@"; }
check_failure() {
  local want_rc=$1 one_line=$2 name=$3 needle=$4
  shift 4
  checks=$((checks + 1))
  timeout 60 "$@" >"$tmp/out" 2>"$tmp/err"
  local rc=$? lines
  lines=$(grep -c '' "$tmp/err")
  if [ "$rc" -ne "$want_rc" ] || { [ "$one_line" -eq 1 ] && [ "$lines" -ne 1 ]; } || ! head -1 "$tmp/err" | grep -qF -- "$needle"; then
    echo "FAIL $name: exit $rc (want $want_rc), $lines stderr line(s), want '$needle' in the first:" >&2
    sed 's/^/    /' "$tmp/err" | head -5 >&2
    fails=$((fails + 1))
  else
    echo "ok   $name: $(head -1 "$tmp/err")"
  fi
}

golden=$data/golden_linear
inputs=$golden/inputs.safetensors
size=$(stat -c %s "$golden/weights.safetensors")

# Model folders: missing folder, missing / malformed config.json, missing / truncated / garbage weights.
mkdir -p "$tmp/m_noconf" "$tmp/m_badconf" "$tmp/m_noweights" "$tmp/m_trunc" "$tmp/m_trunc8" "$tmp/m_garbage" "$tmp/m_wrongconf"
cp "$golden/weights.safetensors" "$tmp/m_noconf/"
printf '{"model": {"enc_embed_dim": ' >"$tmp/m_badconf/config.json"
cp "$golden/weights.safetensors" "$tmp/m_badconf/"
cp "$golden/config.json" "$tmp/m_noweights/"
for m in m_trunc m_trunc8 m_garbage m_wrongconf; do cp "$golden/config.json" "$tmp/$m/"; done
head -c $((size / 2)) "$golden/weights.safetensors" >"$tmp/m_trunc/weights.safetensors"
head -c 8 "$golden/weights.safetensors" >"$tmp/m_trunc8/weights.safetensors"
head -c 4096 /dev/urandom >"$tmp/m_garbage/weights.safetensors"
cp "$data/golden_dpt/weights.safetensors" "$tmp/m_wrongconf/"  # weights of another model
trace=(trace --inputs "$inputs" --rule ttt3r --out "$tmp/trace.safetensors")
expect_failure "trace: model folder missing" "$tmp/nonexistent" "$afg" "${trace[@]}" --model "$tmp/nonexistent"
expect_failure "trace: config.json missing" "config.json" "$afg" "${trace[@]}" --model "$tmp/m_noconf"
expect_failure "trace: config.json malformed" "config.json" "$afg" "${trace[@]}" --model "$tmp/m_badconf"
expect_failure "trace: weights missing" "weights.safetensors" "$afg" "${trace[@]}" --model "$tmp/m_noweights"
expect_failure "trace: weights truncated to half" "weights.safetensors" "$afg" "${trace[@]}" --model "$tmp/m_trunc"
expect_failure "trace: weights truncated to 8 bytes" "weights.safetensors" "$afg" "${trace[@]}" --model "$tmp/m_trunc8"
expect_failure "trace: weights are garbage" "weights.safetensors" "$afg" "${trace[@]}" --model "$tmp/m_garbage"
expect_failure "trace: weights of another model" "weights.safetensors" "$afg" "${trace[@]}" --model "$tmp/m_wrongconf"

# Inputs files: missing, truncated, not safetensors, no frames.
head -c $(( $(stat -c %s "$inputs") / 2 )) "$inputs" >"$tmp/inputs_trunc.safetensors"
printf 'not a safetensors file' >"$tmp/inputs_text.safetensors"
cp "$golden/weights.safetensors" "$tmp/inputs_noframes.safetensors"
tr=(trace --model "$golden" --rule ttt3r --out "$tmp/trace.safetensors")
expect_failure "trace: inputs missing" "$tmp/nope.safetensors" "$afg" "${tr[@]}" --inputs "$tmp/nope.safetensors"
expect_failure "trace: inputs truncated" "inputs_trunc.safetensors" "$afg" "${tr[@]}" --inputs "$tmp/inputs_trunc.safetensors"
expect_failure "trace: inputs not safetensors" "inputs_text.safetensors" "$afg" "${tr[@]}" --inputs "$tmp/inputs_text.safetensors"
expect_failure "trace: inputs without frames" "inputs_noframes.safetensors" "$afg" "${tr[@]}" --inputs "$tmp/inputs_noframes.safetensors"

# Unwritable output: a folder without write permission (root ignores that, so as root an immutable folder, or
# else a read-only tmpfs mounted on it); skipped only when none of these holds here.
mkdir -p "$tmp/ro"
if [ "$(id -u)" -ne 0 ]; then
  chmod 555 "$tmp/ro"
elif ! chattr +i "$tmp/ro" 2>/dev/null; then
  mount -t tmpfs -o ro,size=16k tmpfs "$tmp/ro" 2>/dev/null
fi
if touch "$tmp/ro/probe" 2>/dev/null; then
  rm -f "$tmp/ro/probe"
  skip "trace: output folder not writable: no folder here that this user cannot write (chmod, chattr +i, mount)"
else
  expect_failure "trace: output folder not writable" "$tmp/ro/trace.safetensors" "$afg" trace --model "$golden" --inputs "$inputs" --out "$tmp/ro/trace.safetensors"
fi
expect_failure "trace: output folder missing" "$tmp/no/such/dir/trace.safetensors" "$afg" trace --model "$golden" --inputs "$inputs" --out "$tmp/no/such/dir/trace.safetensors"

# afg eval traj: malformed trajectory files name the file (and line).
printf '0 0 0 0 0 0 0 1\n1 1 0 0 0 0 0 1\n' >"$tmp/gt.txt"
printf '0 0 0 0 0 0 0 1\n1 1 zero 0 0 0 0 1\n' >"$tmp/est_bad.txt"
if "$afg" eval traj --help >/dev/null 2>&1; then
  expect_failure "eval traj: malformed line" "est_bad.txt:2" "$afg" eval traj --gt "$tmp/gt.txt" --est "$tmp/est_bad.txt"
  expect_usage_failure "eval traj: missing file" "$tmp/none.txt" "$afg" eval traj --gt "$tmp/none.txt" --est "$tmp/gt.txt"
else
  skip "eval traj: this afg has no 'eval traj' command"
fi

# afg run (when built): corrupt image in a folder, malformed rgb.txt, truncated model, unwritable output.
if "$afg" run --help >/dev/null 2>&1; then
  mkdir -p "$tmp/seq_corrupt" "$tmp/tum_bad"
  printf 'garbage' >"$tmp/seq_corrupt/frame_000.png"
  printf '# rgb\n1.0 rgb/a.png\nnot-a-number rgb/b.png\n' >"$tmp/tum_bad/rgb.txt"
  expect_failure "run: corrupt image" "frame_000.png" "$afg" run --random tiny --input "$tmp/seq_corrupt" --rule ttt3r --out "$tmp/run1"
  expect_failure "run: malformed rgb.txt" "rgb.txt" "$afg" run --random tiny --input "$tmp/tum_bad" --rule ttt3r --out "$tmp/run2"
  expect_failure "run: weights truncated" "weights.safetensors" "$afg" run --model "$tmp/m_trunc" --input "synthetic:room,frames=2" --rule ttt3r --out "$tmp/run3"
  printf 'x' >"$tmp/a_file"
  expect_failure "run: output path is a file" "$tmp/a_file" "$afg" run --random tiny --input "synthetic:room,frames=2" --rule ttt3r --out "$tmp/a_file"
  expect_failure "run: output folder below a file" "$tmp/a_file/sub" "$afg" run --random tiny --input "synthetic:room,frames=2" --rule ttt3r --out "$tmp/a_file/sub"
  # --device cuda where the build has no CUDA backend, or the machine no GPU: one line saying which
  if ! command -v nvidia-smi >/dev/null 2>&1; then
    expect_failure "run: --device cuda without a usable CUDA backend" "--device cuda" "$afg" run --random tiny --device cuda --input "synthetic:room,frames=2" --rule ttt3r --out "$tmp/run_cuda"
  else
    skip "run: --device cuda without a usable CUDA backend: this machine has a GPU (nvidia-smi)"
  fi

  # SIGINT stops the run after the current frame (exit 130) with every output file complete: as many poses as
  # gates.csv rows, summary.json parses and says interrupted, points.ply's size matches its vertex count. python3
  # starts afg with SIGINT at its default (a shell's background job would inherit it ignored).
  checks=$((checks + 1))
  if python3 - "$afg" "$tmp/sigint" <<'PY'
import json, os, re, signal, subprocess, sys, time
afg, out = sys.argv[1], sys.argv[2]
p = subprocess.Popen([afg, "run", "--random", "tiny", "--input", "synthetic:room,frames=100000,size=64x48", "--size", "64",
                      "--rule", "afg-pose", "--quiet", "--out", out],
                     stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                     preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
deadline = time.time() + 60
while time.time() < deadline:  # wait until some frames are done
    try:
        if sum(1 for l in open(os.path.join(out, "trajectory.txt")) if not l.startswith("#")) >= 5: break
    except OSError:
        pass
    time.sleep(0.05)
p.send_signal(signal.SIGINT)
_, err = p.communicate(timeout=60)
err = err.decode()
def fail(m):
    print("FAIL run: SIGINT: " + m + "; stderr: " + err.strip(), file=sys.stderr); sys.exit(1)
if p.returncode != 130: fail("exit %d (want 130)" % p.returncode)
traj = [l for l in open(os.path.join(out, "trajectory.txt")) if not l.startswith("#")]
gates = [l for l in open(os.path.join(out, "gates.csv")) if l[:1].isdigit()]
s = json.load(open(os.path.join(out, "summary.json")))
if not s.get("interrupted"): fail("summary.json does not say interrupted")
if not (len(traj) == len(gates) == s.get("frames")): fail("poses %d, gates.csv rows %d, summary frames %s" % (len(traj), len(gates), s.get("frames")))
if any(len(l.split()) != 8 for l in traj) or not open(os.path.join(out, "trajectory.txt")).read().endswith("\n"): fail("partial trajectory line")
ply = open(os.path.join(out, "points.ply"), "rb").read()
head = ply[:ply.index(b"end_header\n") + 11]
n = int(re.search(rb"element vertex (\d+)", head).group(1))
record = 19 if b"property float confidence" in head else 15  # xyz float32, rgb uint8 (, confidence float32)
if len(ply) != len(head) + record * n: fail("points.ply holds %d bytes for %d vertices" % (len(ply), n))
print("ok   run: SIGINT after %d frames: exit 130, %d poses, points.ply %d vertices, summary.json interrupted" % (len(traj), len(traj), n))
PY
  then :; else fails=$((fails + 1)); fi
else
  skip "run: this afg has no 'run' command (corrupt image, rgb.txt, truncated model, output paths, SIGINT)"
fi

echo "$((checks - fails))/$checks checks passed, $skips block(s) skipped"
[ "$fails" -eq 0 ] || exit 1
[ "$skips" -eq 0 ] || exit 77
