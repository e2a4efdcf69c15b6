#!/bin/sh
# Makes sure a Vulkan driver exists: installs the software one (lavapipe, Debian/Ubuntu
# package mesa-vulkan-drivers) when the machine has none. Real GPU drivers are left alone.
#
# On Debian 12 (bookworm) it takes lavapipe from bookworm-backports (Mesa 25) rather than
# bookworm's own Mesa 22.3: the visibility kernels run about 1.2-1.5x and a diffusion plan
# about 1.15x faster on it (BENCHMARKS.md, "Mesa 25 against Mesa 22.3").
# DIFFIPPO_STABLE_MESA=1 keeps bookworm's Mesa; if the backports install fails, the stable
# package is installed instead.
set -e
for d in /usr/share/vulkan/icd.d /etc/vulkan/icd.d /usr/local/share/vulkan/icd.d; do
    if ls "$d"/*.json >/dev/null 2>&1; then
        exit 0
    fi
done
case "$(uname -s)" in
    Darwin) exit 0 ;; # Metal needs no driver package
esac
if ! command -v apt-get >/dev/null 2>&1; then
    echo "no Vulkan driver found; install your GPU's driver or Mesa's lavapipe (mesa-vulkan-drivers)" >&2
    exit 1
fi
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
export DEBIAN_FRONTEND=noninteractive
codename=""
if [ -r /etc/os-release ]; then
    codename="$(. /etc/os-release && [ "${ID:-}" = debian ] && echo "${VERSION_CODENAME:-}" || true)"
fi
if [ "$codename" = bookworm ] && [ -z "${DIFFIPPO_STABLE_MESA:-}" ]; then
    echo "no Vulkan driver found: installing mesa-vulkan-drivers (lavapipe) from bookworm-backports" >&2
    added=""
    if ! grep -rqs "bookworm-backports" /etc/apt/sources.list /etc/apt/sources.list.d/; then
        added=/etc/apt/sources.list.d/bookworm-backports.list
        echo "deb http://deb.debian.org/debian bookworm-backports main" | $SUDO tee "$added" >/dev/null
    fi
    if $SUDO apt-get update -qq &&
        $SUDO apt-get install -y -qq -t bookworm-backports mesa-vulkan-drivers >/dev/null; then
        exit 0
    fi
    echo "bookworm-backports failed: installing bookworm's mesa-vulkan-drivers" >&2
    if [ -n "$added" ]; then $SUDO rm -f "$added"; fi
    $SUDO apt-get update -qq
else
    echo "no Vulkan driver found: installing mesa-vulkan-drivers (lavapipe)" >&2
    $SUDO apt-get update -qq
fi
$SUDO apt-get install -y -qq mesa-vulkan-drivers >/dev/null
