#!/usr/bin/env bash
# Fuzzes every target: `fuzz/run.sh [RUNS]` (default 1,000,000 executions a target; the issue's
# bar) or `fuzz/run.sh --seconds 60` (the short run). Needs the nightly toolchain and cargo-fuzz
# (`cargo +nightly install cargo-fuzz`). The corpus is seeded from ../shared's real scans when
# they are there. A crash leaves its input in fuzz/artifacts/<target>/ and fails the script.
set -euo pipefail
cd "$(dirname "$0")"
limit=(-runs="${1:-1000000}")
if [ "${1:-}" = "--seconds" ]; then
  limit=(-max_total_time="${2:-60}")
fi
scans=../../shared/data/kitti-real
if [ -d "$scans" ]; then
  python3 seed_corpus.py "$scans" corpus
else
  echo "note: $scans is absent; fuzzing from an empty corpus"
fi
targets=(cloud_parsers http_json proto_request options)
cargo +nightly fuzz build -O
for t in "${targets[@]}"; do
  mkdir -p "corpus/$t"
  echo "== $t"
  # 2 GB of memory, 10 s an input, at most 1 MB inputs: an input that needs more is a finding.
  cargo +nightly fuzz run -O "$t" "corpus/$t" -- "${limit[@]}" -rss_limit_mb=2048 -timeout=10 \
    -max_len=1048576 -print_final_stats=1 2>&1 | grep -E "^#[0-9]+.*(DONE|pulse)|stat::number_of_executed_units|stat::peak_rss_mb|ERROR|panicked|SUMMARY" || true
  if ls "artifacts/$t"/crash-* "artifacts/$t"/oom-* "artifacts/$t"/timeout-* >/dev/null 2>&1; then
    echo "FAIL: $t left findings in fuzz/artifacts/$t"
    exit 1
  fi
done
echo "all targets clean"
