#!/usr/bin/env bash
# dip-rig quick start. Two commands, each sets up whatever it needs first:
#   ./dev.sh demo   venv + packages + FMU build, then a closed-loop co-simulation on the
#                   default (virtual-time CAN) bus; prints where its MCAP log went
#   ./dev.sh test   the same set-up plus Debian packages for the real-vcan tests (User-Mode
#                   Linux), then the whole test suite (pytest, ruff, mypy); extra args go to pytest
set -euo pipefail
cd "$(dirname "$0")"

setup() {
    python3 -c 'import sys; sys.exit(sys.version_info < (3, 11))' || {
        echo "dip-rig needs Python 3.11 or newer; python3 is $(python3 --version 2>&1)" >&2
        exit 1
    }
    tools/apt-ensure gcc libc6-dev
    python3 -c 'import ensurepip, venv' 2>/dev/null || tools/apt-ensure python3-venv
    # a venv left half-made (interrupted, no pip) is made again
    .venv/bin/python -m pip --version >/dev/null 2>&1 || python3 -m venv --clear .venv
    local stamp=".venv/.stamp-$(sha256sum pyproject.toml | cut -c1-16)"
    if [ ! -f "$stamp" ]; then
        .venv/bin/python -m pip install -q --disable-pip-version-check -e '.[test,plots]'
        rm -f .venv/.stamp-*; touch "$stamp"
    fi
    .venv/bin/dip-rig build-fmu >/dev/null  # fast, and proves the C toolchain works
    # the compiled hot path (rig.compiled): mypyc into build/compiled/<key>/, once per change
    # of the sources (about a minute); it needs the interpreter's C headers
    .venv/bin/python -c 'import os, sys, sysconfig
sys.exit(not os.path.exists(os.path.join(sysconfig.get_paths()["include"], "Python.h")))' \
        || tools/apt-ensure python3-dev
    if ! .venv/bin/python tools/build_compiled.py >.venv/build-compiled.log 2>&1; then
        cat .venv/build-compiled.log >&2
        echo "dev.sh: building the compiled hot path failed (log above)" >&2
        exit 1
    fi
    # bytecode for every module now: a real-time run that imports a module for the first time
    # (User-Mode Linux: over hostfs) would otherwise write it mid-loop and stall for ms
    .venv/bin/python -m compileall -q rig cosim tests benchmarks >/dev/null
}

case "${1:-}" in
    demo)
        setup
        .venv/bin/dip-rig model
        .venv/bin/dip-rig simulate --lqr --duration 10 --theta1 3 --theta2 3
        ;;
    test)
        shift
        tools/apt-ensure cmake can-utils  # can-utils: log2asc for tests/rig/logs/test_can_utils.py
        tests/uml/install_deps.sh
        setup
        exec .venv/bin/python -m pytest "$@"
        ;;
    *)
        echo "usage: $0 demo | test [pytest args]" >&2
        exit 2
        ;;
esac
