#!/usr/bin/env bash
# What tests/test_containers.py needs, made once and kept in $MRTA_CACHE (default /var/cache/mrta):
#   - podman, podman-compose, debootstrap, qemu-user-static (Debian's packages);
#   - containers.conf with default_ulimits = [] (sandboxes that forbid setrlimit in containers);
#   - localhost/mrta-base:bookworm, a minimal Debian with python3 (debootstrap, podman import), the
#     base the test builds the project's image on where image registries cannot be reached;
#   - wheels-amd64/: the project's dependencies, so that image builds need no network;
#   - rootfs-arm64/: an arm64 Debian with the project's dependencies (aarch64 wheels) in
#     /opt/mrta, where one robot runs under qemu user-mode emulation.
# Needs root and apt-get; each step is skipped when its result is there already. A step that fails
# says so and the rest go on: the tests that need it are skipped with the reason.
set -uo pipefail
cd "$(dirname "$0")/.."
CACHE=${MRTA_CACHE:-/var/cache/mrta}
SUITE=bookworm
MIRROR=${MRTA_DEBIAN_MIRROR:-http://deb.debian.org/debian}
PIP=.venv/bin/pip
note() { echo "containers: $*" >&2; }

if [ "$(id -u)" != 0 ] || ! command -v apt-get >/dev/null 2>&1; then
  note "not root or no apt-get: container tests will be skipped"; exit 0
fi
mkdir -p "$CACHE"
missing=""
for cmd in podman:podman podman-compose:podman-compose debootstrap:debootstrap qemu-aarch64-static:qemu-user-static; do
  command -v "${cmd%%:*}" >/dev/null 2>&1 || missing="$missing ${cmd##*:}"
done
if [ -n "$missing" ]; then
  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $missing binfmt-support >/dev/null) \
    || note "could not install$missing"
fi
command -v podman >/dev/null 2>&1 || { note "no podman"; exit 0; }

conf=/etc/containers/containers.conf
if ! grep -q '^default_ulimits' "$conf" 2>/dev/null; then
  if [ -s "$conf" ]; then
    note "$conf exists without default_ulimits: left alone (add 'default_ulimits = []' under [containers] if containers fail on setrlimit)"
  else
    mkdir -p /etc/containers && printf '[containers]\ndefault_ulimits = []\n' > "$conf"
  fi
fi

# the Debian base image
if ! podman image exists localhost/mrta-base:$SUITE; then
  root="$CACHE/rootfs-amd64"
  if [ ! -x "$root/usr/bin/python3" ]; then
    rm -rf "$root"
    debootstrap --variant=minbase --include=python3,python3-venv,python3-pip $SUITE "$root" "$MIRROR" \
      > "$CACHE/debootstrap-amd64.log" 2>&1 || note "debootstrap (amd64) failed: see $CACHE/debootstrap-amd64.log"
  fi
  if [ -x "$root/usr/bin/python3" ]; then
    tar -C "$root" -c . | podman import -q - localhost/mrta-base:$SUITE >/dev/null || note "podman import failed"
  fi
fi

# wheelhouses: this machine's (for image builds) and aarch64 (for the emulated robot), for the
# dependencies pyproject.toml names now (a stamp per list of them: other edits keep the cache)
stamp=$(.venv/bin/python -c 'import hashlib, tomllib; d = tomllib.load(open("pyproject.toml", "rb"))["project"]
print(hashlib.sha1(repr(d["dependencies"]).encode()).hexdigest()[:12])')
if [ ! -f "$CACHE/wheels-amd64/.stamp-$stamp" ]; then
  rm -rf "$CACHE/wheels-amd64" && mkdir -p "$CACHE/wheels-amd64"
  $PIP download -q -d "$CACHE/wheels-amd64" . "setuptools>=77" 2>/dev/null \
    && rm -f "$CACHE"/wheels-amd64/mrta-* && touch "$CACHE/wheels-amd64/.stamp-$stamp" \
    || note "pip download (amd64) failed"
fi
if [ ! -f "$CACHE/wheels-arm64/.stamp-$stamp" ]; then
  rm -rf "$CACHE/wheels-arm64" && mkdir -p "$CACHE/wheels-arm64"
  $PIP wheel -q --no-deps -w "$CACHE/wheels-arm64" . 2>/dev/null && rm -rf build \
    && $PIP download -q --only-binary=:all: --platform manylinux2014_aarch64 --platform manylinux_2_28_aarch64 \
         --platform manylinux_2_34_aarch64 --python-version 3.11 --implementation cp \
         -d "$CACHE/wheels-arm64" --find-links "$CACHE/wheels-arm64" mrta 2>/dev/null \
    && touch "$CACHE/wheels-arm64/.stamp-$stamp" || note "pip download (aarch64) failed"
fi

# the arm64 root file system, with the dependencies in /opt/mrta (under emulation: a few minutes)
if [ ! -e /proc/sys/fs/binfmt_misc/register ]; then
  mount -t binfmt_misc binfmt_misc /proc/sys/fs/binfmt_misc 2>/dev/null || note "cannot mount binfmt_misc"
fi
if [ ! -e /proc/sys/fs/binfmt_misc/qemu-aarch64 ] && command -v update-binfmts >/dev/null 2>&1; then
  update-binfmts --enable qemu-aarch64 2>/dev/null || note "cannot register qemu-aarch64 with binfmt_misc"
fi
arm="$CACHE/rootfs-arm64"
if [ -e /proc/sys/fs/binfmt_misc/qemu-aarch64 ] && [ -f "$CACHE/wheels-arm64/.stamp-$stamp" ] \
   && [ ! -f "$arm/opt/mrta/.stamp-$stamp" ]; then
  if [ ! -x "$arm/usr/bin/python3" ]; then
    rm -rf "$arm"
    debootstrap --arch=arm64 --variant=minbase --include=python3,python3-venv $SUITE "$arm" "$MIRROR" \
      > "$CACHE/debootstrap-arm64.log" 2>&1 || note "debootstrap (arm64) failed: see $CACHE/debootstrap-arm64.log"
  fi
  if [ -x "$arm/usr/bin/python3" ]; then
    in_arm() { env -i PATH=/usr/sbin:/usr/bin:/sbin:/bin chroot "$arm" "$@"; }  # (a clean environment)
    rm -rf "$arm/opt/mrta" "$arm/wheels" && cp -r "$CACHE/wheels-arm64" "$arm/wheels"
    in_arm /usr/bin/python3 -m venv /opt/mrta \
      && in_arm /opt/mrta/bin/pip install -q --no-index --find-links /wheels mrta \
      && in_arm /opt/mrta/bin/pip uninstall -q -y mrta \
      && touch "$arm/opt/mrta/.stamp-$stamp" || note "installing the aarch64 wheels failed"
    rm -rf "$arm/wheels"
  fi
fi
exit 0
