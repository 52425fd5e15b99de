#!/usr/bin/env bash
# Kestrel's tests on a fresh machine: install what the suite needs that the machine lacks, then
# run the whole suite (`cargo test --workspace --exclude kestrel-benches --exclude
# kestrel-python --release`, extra arguments passed on).
#
# What it installs, only where missing:
# - Debian's chromium (the browser test of report.html), nftables and iproute2 (the tests of
#   flights across hosts make network namespaces and a lossy link), with apt-get;
# - the Python packages of a flight-log reader that is not Kestrel's (mcap, its protobuf
#   decoder), into a virtual environment under target/, which comes first on the tests' PATH;
# - Kestrel's own Python package (./python, which pip builds with maturin from PyPI), into the
#   same environment, every time.
#
# Several tests need root (a second user, a tmpfs, network namespaces): run it as root, or with
# sudo at hand. Plain `cargo test` works too where all this is present; a test whose prerequisite
# is missing fails and names it.
set -euo pipefail
cd "$(dirname "$0")"

as_root() {
    if [ "$(id -u)" = 0 ]; then "$@"; else sudo "$@"; fi
}

apt_updated=false
apt_install() {
    if ! $apt_updated; then
        as_root apt-get update -q
        apt_updated=true
    fi
    DEBIAN_FRONTEND=noninteractive as_root apt-get install -y -q "$@"
}

missing=()
command -v chromium >/dev/null || missing+=(chromium)
command -v nft >/dev/null || missing+=(nftables)
command -v ip >/dev/null || missing+=(iproute2)
command -v useradd >/dev/null || missing+=(passwd)
if [ ${#missing[@]} -gt 0 ]; then
    echo "== test prerequisites from Debian: ${missing[*]}"
    apt_install "${missing[@]}"
fi

# The pinned readers: what the flight-log test reads the log with, as a user of Foxglove's
# Python tools would.
venv=target/test-python
python_packages=(mcap==1.6.0 mcap-protobuf-support==0.6.0 protobuf==7.37.1)
if ! "$venv/bin/python" -c "import mcap, mcap_protobuf, google.protobuf" 2>/dev/null; then
    echo "== test prerequisites from PyPI, into $venv: ${python_packages[*]}"
    rm -rf "$venv"
    mkdir -p target
    if ! python3 -m venv "$venv" 2>/dev/null; then
        apt_install python3-venv
        python3 -m venv "$venv"
    fi
    "$venv/bin/python" -m pip install --quiet --disable-pip-version-check "${python_packages[@]}"
fi
# Kestrel's own Python package (python/: the controller endpoint for a law in Python, built by
# maturin), installed anew every time so that its tests fly this tree's code; cargo rebuilds only
# what changed.
echo "== Kestrel's Python package: pip install ./python into $venv"
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check --force-reinstall --no-deps ./python
export PATH="$PWD/$venv/bin:$PATH"

# Every package but two that hold no test:
# - the criterion benches (`cargo bench -p kestrel-benches`): criterion would turn on features of
#   crates the runtime shares (rayon's, regex's), and the suite would then rebuild the whole
#   runtime instead of reusing what `cargo build --release` (the README's first command) built;
# - the Python extension (python/, `test = false`), which pip has just built and installed: built
#   here too, pyo3's build script would take the system interpreter instead of the environment's
#   and pyo3 would be rebuilt on every run, here and again by the next pip install.
echo "== tests: cargo test --workspace --exclude kestrel-benches --exclude kestrel-python --release $*"
exec cargo test --workspace --exclude kestrel-benches --exclude kestrel-python --release "$@"
