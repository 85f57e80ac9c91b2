#!/usr/bin/env bash
# bench/cpu names a CPU from its cpuinfo: each case below is a cpuinfo of a known part (vendor, family, model as the
# kernel prints them, values from the vendors' family/model tables) and the folder name its results must go to.
#   tests/bench/cpu_names.sh BENCH_CPU
set -euo pipefail
cpu=$1
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
fails=0
check() {  # check VENDOR FAMILY MODEL WANT
  printf 'vendor_id\t: %s\ncpu family\t: %s\nmodel\t\t: %s\nmodel name\t: test part\nflags\t\t: fpu sse4_2 avx avx2 fma\n' \
    "$1" "$2" "$3" > "$tmp/cpuinfo"
  local got
  got=$(CPUINFO="$tmp/cpuinfo" "$cpu" slug)
  if [ "$got" != "$4" ]; then
    echo "FAIL: $1 family $2 model $3: expected $4, got $got"
    fails=$((fails + 1))
  fi
}
check AuthenticAMD 25 1 zen3      # EPYC 7003 (Milan)
check AuthenticAMD 25 33 zen3     # Ryzen 5000 (Vermeer)
check AuthenticAMD 25 80 zen3     # Ryzen 5000 mobile (Cezanne)
check AuthenticAMD 25 17 zen4     # EPYC 9004 (Genoa)
check AuthenticAMD 25 97 zen4     # Ryzen 7000 (Raphael)
check AuthenticAMD 25 160 zen4    # EPYC 97x4 (Bergamo)
check AuthenticAMD 26 2 zen5      # EPYC 9005 (Turin)
check AuthenticAMD 23 49 zen2     # EPYC 7002 (Rome)
check GenuineIntel 6 85 skylake-sp
check GenuineIntel 6 143 sapphirerapids
check GenuineIntel 6 42 intel-f6-m42
check SomeVendor 7 3 somevendor-f7-m3
# describe names the part, its microarchitecture and the flags that matter here
printf 'vendor_id\t: AuthenticAMD\ncpu family\t: 26\nmodel\t\t: 2\nmodel name\t: AMD EPYC\nflags\t\t: fpu avx512f avx2 mmx\n' > "$tmp/cpuinfo"
got=$(CPUINFO="$tmp/cpuinfo" "$cpu" describe)
case "$got" in
  "AMD EPYC (zen5: vendor AuthenticAMD, family 26, model 2), "*"; flags: avx2 avx512f") ;;
  *) echo "FAIL: describe: got '$got'"; fails=$((fails + 1)) ;;
esac
[ "$(CPUINFO="$tmp/cpuinfo" "$cpu" results)" = bench/results/zen5 ] || { echo "FAIL: results folder"; fails=$((fails + 1)); }
[ "$fails" = 0 ] && echo "bench/cpu: every case named as expected"
exit $((fails > 0))
