#!/usr/bin/env bash
# Set everything up in ./.venv and run one job. The README's two commands:
#   bash tools/dev.sh reproduce   # the paper's two cases on the ideal plant and in the faithful world (MuJoCo), report in out/report
#   bash tools/dev.sh test        # the test suite (--refresh-slow: remeasure the quick subset's slow list)
# and the gate .ci/run adds to them:
#   bash tools/dev.sh lint        # ruff on the whole tree, mypy --strict (settings: pyproject.toml) on firmware/,
#                                 # hal/, host_sim/ and tools/
#   bash tools/dev.sh lint host_sim       # mypy on the folders named instead
#   bash tools/dev.sh docs        # the docs site (MkDocs) into build/site, --strict: a broken link fails
# and what real-time HIL runs use beside them, where the machine allows (docs/reliability.md):
#   bash tools/dev.sh rt-tests    # cyclictest (Debian's rt-tests), through apt-get as root; says why not otherwise
set -euo pipefail
cd "$(dirname "$0")/.."
job=${1:-}
shift || true
py=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
    echo "== creating .venv with $($py --version)"
    "$py" -m venv .venv
fi
case "$job" in
    test)
        echo "== installing mwomr[test,cluster] (editable)"
        .venv/bin/python -m pip install --disable-pip-version-check -q -e '.[test,cluster]'
        if [ "${1:-}" = --refresh-slow ]; then
            # The quick subset's slow list from measured CPU seconds (tools/cpu_durations.py: each test's own and
            # its waited-for subprocesses', which the load does not inflate as it does wall time; then
            # tools/slow_tests.py): every test not marked slow in its own file, one process, at nice 19.
            shift
            mkdir -p build
            load=$(cut -d' ' -f1-3 /proc/loadavg)
            echo "== measuring CPU seconds into build/cpu-durations.txt (one process, nice 19; load: $load)"
            CI=true MWOMR_SLOW_LIST=off MWOMR_CPU_DURATIONS=build/cpu-durations.txt nice -n 19 .venv/bin/python \
                -m pytest -m "not slow" -p no:xdist -p no:randomly -p mwomr.tools.cpu_durations -q \
                >build/durations.txt 2>&1 || true
            exec .venv/bin/python -m mwomr.tools.slow_tests build/cpu-durations.txt \
                --how "CPU seconds, own and waited-for subprocesses', one process, nice 19, load $load" "$@"
        fi
        # Both cores by default (pytest-xdist): MWOMR_TEST_WORKERS=1 runs the suite in one process, and an
        # explicit -n/--numprocesses or -p no:xdist given here wins.
        workers=(-n "${MWOMR_TEST_WORKERS:-2}")
        for a in "$@"; do
            case "$a" in -n|-n*|--numprocesses*|no:xdist) workers=() ;; esac
        done
        [ "${MWOMR_TEST_WORKERS:-2}" = 1 ] && workers=()
        echo "== running the tests${workers[*]:+ (${workers[*]})}"
        exec .venv/bin/python -m pytest "${workers[@]}" "$@"
        ;;
    lint)
        echo "== installing mwomr[lint] (editable)"
        .venv/bin/python -m pip install --disable-pip-version-check -q -e '.[lint]'
        echo "== ruff check ."
        .venv/bin/ruff check .
        # mypy names a module after the folders above it that hold an __init__.py, and this repository's root is
        # the package itself: checked as "firmware", a module is <name of the clone>.firmware, which breaks for
        # a clone named "mwomr-2" and differs between clones. So mypy sees the tree through a link named mwomr,
        # and checks it as the installed package mwomr.* (the names the code imports).
        root=$(mktemp -d)
        trap 'rm -rf "$root"' EXIT
        ln -s "$PWD" "$root/mwomr"
        pkgs=()
        for d in "${@:-firmware hal host_sim tools}"; do
            for p in $d; do pkgs+=(-p "mwomr.${p%/}"); done
        done
        echo "== mypy ${pkgs[*]}"
        MYPYPATH="$root" .venv/bin/mypy "${pkgs[@]}"
        ;;
    docs)
        echo "== installing mwomr[docs] (editable)"
        .venv/bin/python -m pip install --disable-pip-version-check -q -e '.[docs]'
        echo "== mkdocs build --strict"
        # (not --quiet: it hides the warnings from the strict count, and a broken link passes)
        exec .venv/bin/mkdocs build --strict "$@"
        ;;
    reproduce)
        echo "== installing mwomr[host,physics] (editable)"
        .venv/bin/python -m pip install --disable-pip-version-check -q -e '.[host,physics]'
        exec .venv/bin/mwomr reproduce --out out/report "$@"
        ;;
    rt-tests)
        if command -v cyclictest >/dev/null; then
            echo "== cyclictest is here: $(command -v cyclictest)"
        elif [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null; then
            echo "== installing rt-tests (cyclictest) with apt-get"
            apt-get install -y -q rt-tests >/dev/null
            command -v cyclictest
        else
            echo "rt-tests: not installed, and this is not root with apt-get: install Debian's rt-tests" \
                 "(cyclictest) by hand; real-time runs then go without the independent stall probe" >&2
            exit 125
        fi
        ;;
    *)
        echo "usage: bash tools/dev.sh {test|reproduce|lint|docs|rt-tests} [args...]" >&2
        exit 2
        ;;
esac
