#!/bin/sh
# Makes sure a Vulkan driver exists: installs the software one (lavapipe, Debian/Ubuntu
# package mesa-vulkan-drivers) when the machine has none. Real GPU drivers are left alone.
set -e
for d in /usr/share/vulkan/icd.d /etc/vulkan/icd.d /usr/local/share/vulkan/icd.d; do
    if ls "$d"/*.json >/dev/null 2>&1; then
        exit 0
    fi
done
case "$(uname -s)" in
    Darwin) exit 0 ;; # Metal needs no driver package
esac
if command -v apt-get >/dev/null 2>&1; then
    SUDO=""
    if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
    echo "no Vulkan driver found: installing mesa-vulkan-drivers (lavapipe)" >&2
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq mesa-vulkan-drivers >/dev/null
else
    echo "no Vulkan driver found; install your GPU's driver or Mesa's lavapipe (mesa-vulkan-drivers)" >&2
    exit 1
fi
