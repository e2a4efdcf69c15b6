#!/bin/sh
# Makes sure a Vulkan driver exists: installs the software one (lavapipe, Debian/Ubuntu
# package mesa-vulkan-drivers) when the machine has none. Real GPU drivers are left alone.
#
# On Debian 12 (bookworm) and 13 (trixie) it takes lavapipe from the release's backports
# (Mesa 25 on bookworm instead of its own 22.3; Mesa 26 on trixie instead of its own 25.0):
# on bookworm the visibility kernels run about 1.2-1.5x and a diffusion plan about 1.15x faster
# (BENCHMARKS.md, "Mesa 25 against Mesa 22.3"); Mesa 26 turns storage-buffer loads with a
# per-lane address into hardware gathers, and the network GEMMs run about 1.4x faster on it
# (BENCHMARKS.md, "Mesa 26 (trixie-backports) against Mesa 25").
# DIFFIPPO_STABLE_MESA=1 keeps the release's own Mesa; if the backports install fails, the
# stable package is installed instead.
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
case "$codename" in
    bookworm | trixie) backports="$codename-backports" ;;
    *) backports="" ;;
esac
if [ -n "$backports" ] && [ -z "${DIFFIPPO_STABLE_MESA:-}" ]; then
    echo "no Vulkan driver found: installing mesa-vulkan-drivers (lavapipe) from $backports" >&2
    added=""
    if ! grep -rqs "$backports" /etc/apt/sources.list /etc/apt/sources.list.d/; then
        added="/etc/apt/sources.list.d/$backports.list"
        echo "deb http://deb.debian.org/debian $backports main" | $SUDO tee "$added" >/dev/null
    fi
    if $SUDO apt-get update -qq &&
        $SUDO apt-get install -y -qq -t "$backports" mesa-vulkan-drivers >/dev/null; then
        exit 0
    fi
    echo "$backports failed: installing $codename's mesa-vulkan-drivers" >&2
    if [ -n "$added" ]; then $SUDO rm -f "$added"; fi
    $SUDO apt-get update -qq
else
    echo "no Vulkan driver found: installing mesa-vulkan-drivers (lavapipe)" >&2
    $SUDO apt-get update -qq
fi
$SUDO apt-get install -y -qq mesa-vulkan-drivers >/dev/null
