#!/usr/bin/env bash
# One entry point for a fresh machine: creates .venv, installs the project, then runs
#   ./run.sh demo   the main job: the HIL demo (heli-devsim + heli-hil, 80 s on the circle)
#   ./run.sh paper  the paper comparison in simulation, into results/paper
#   ./run.sh test   the whole test suite
#   ./run.sh bench  the benchmarks behind docs/benchmarks.md
set -euo pipefail
cd "$(dirname "$0")"
VENV=.venv
PY=${PYTHON:-python3}

setup() {
    if [ ! -x "$VENV/bin/python" ]; then
        "$PY" -m venv "$VENV"
    fi
    # reinstall only when the project's metadata changed
    stamp="$VENV/.installed-$(sha1sum pyproject.toml | cut -c1-12)"
    if [ ! -f "$stamp" ]; then
        echo "installing heli_hil and its dependencies into $VENV (log: $VENV/install.log)"
        if ! { "$VENV/bin/python" -m pip install --upgrade pip &&
               "$VENV/bin/python" -m pip install -e ".[dev]"; } >"$VENV/install.log" 2>&1; then
            tail -n 30 "$VENV/install.log" >&2
            echo "run.sh: installation failed; full log in $VENV/install.log" >&2
            exit 1
        fi
        rm -f "$VENV"/.installed-*
        touch "$stamp"
    fi
}

cmd=${1:-demo}
shift || true
# the Foxglove apps' code for tests/test_foxglove_apps.py, from the npm registry, while
# pip installs (two downloads at once: 10-20 s less on a fresh clone)
node_setup=
if [ "$cmd" = test ] && command -v npm >/dev/null; then
    tests/node/setup.sh &
    node_setup=$!
fi
setup
case "$cmd" in
    demo)  exec "$VENV/bin/heli-demo" "$@" ;;
    paper) exec "$VENV/bin/heli-experiment" paper --out results/paper "$@" ;;
    test)  # the rest in parallel, then the timing-sensitive tests alone (tests/conftest.py);
           # exit 5 is "no test selected" in one phase. With HELI_KERNEL_VM=1 and no vcan0
           # here, the kernel_can tests run in a qemu guest (tools/kernel_vm.py) beside the
           # parallel phase: never beside the realtime one (an emulator's load stalls it)
           guest=; rc3=0
           if [ -n "$node_setup" ]; then wait "$node_setup"; fi
           if [ "${HELI_KERNEL_VM:-0}" = 1 ] && [ ! -e /sys/class/net/vcan0 ]; then
               # the guest writes no bytecode into the shared tree: compile it here, once
               "$VENV/bin/python" -m compileall -q heli_hil controllers device_sim tools >/dev/null
               vmlog=$(mktemp)
               echo "run.sh: kernel_can tests in a qemu guest, beside the parallel phase"
               "$VENV/bin/heli-kernel-vm" --timeout 1200 -- "$VENV/bin/python" -m pytest \
                   -p no:cacheprovider --color=no -q -m kernel_can tests/test_socketcan.py \
                   >"$vmlog" 2>&1 &
               guest=$!
           fi
           rc=0; "$VENV/bin/python" -m pytest -n 2 --dist loadgroup -m "not realtime" "$@" || rc=$?
           [ "$rc" -ne 5 ] || rc=0
           if [ -n "$guest" ]; then
               wait "$guest" || rc3=$?
               echo "run.sh: kernel_can tests in the qemu guest (exit $rc3):"
               grep -v '^\s*$' "$vmlog" | tail -n 60; rm -f "$vmlog"
           fi
           rc2=0; "$VENV/bin/python" -m pytest -m realtime "$@" || rc2=$?
           [ "$rc2" -ne 5 ] || rc2=0
           [ "$rc" -eq 0 ] && [ "$rc2" -eq 0 ] && [ "$rc3" -eq 0 ] ;;
    bench) exec "$VENV/bin/python" -m heli_hil.tools.bench_sim "$@" ;;
    *) echo "usage: ./run.sh [demo|paper|test|bench] [args...]" >&2; exit 2 ;;
esac
