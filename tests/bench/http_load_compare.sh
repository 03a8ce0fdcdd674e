#!/usr/bin/env bash
# The HTTP-load benchmark twice, side by side: on the stock scheduling of the kernel's softirq
# threads, then with them at SCHED_FIFO 60 (below the cycle's 80 and the plant's 70), as a
# PREEMPT_RT setup would run them. Needs root for the second part.
#
#   tests/bench/http_load_compare.sh [DURATION_S=10] [RATE=200]
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
echo "=== stock kernel scheduling (ksoftirqd SCHED_OTHER)"
bash "$here/http_load.sh" "${1:-10}" "${2:-200}" | tail -12
echo
echo "=== ksoftirqd at SCHED_FIFO 60"
SOFTIRQ_PRIO=60 bash "$here/http_load.sh" "${1:-10}" "${2:-200}" | tail -13
