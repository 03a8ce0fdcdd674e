#!/usr/bin/env bash
# Idempotent installer for the "Linux guest with vcan0" tool (see docs/vcan.md).
#
# The host kernel of our CI machines has no CAN, so tests that need SocketCAN run
# inside a QEMU guest booted (via virtme-ng) with a stock Debian kernel, whose
# modules include can/vcan. This script installs everything that needs, on a
# fresh Debian 12 machine, as root:
#   1. Debian packages: qemu-system-x86, kmod, can-utils, iproute2, busybox-static
#      (virtme-ng builds an initramfs with it, since Debian's 9p/virtio are
#      modules), python3-venv.
#   2. One Debian kernel package, fetched by its exact name, unpacked into the
#      cache; its modules copied to /lib/modules/<ver>/ and depmod run.
#   3. virtme-ng from PyPI in its own venv.
# Everything is cached under ${HIL_CACHE:-/var/cache/hil-rig}/vcan, so a second
# run only checks and takes seconds. Each step prints how long it took.
#
# Environment knobs:
#   HIL_CACHE           cache root (default /var/cache/hil-rig)
#   HIL_VCAN_KERNEL     wanted kernel release (default 6.1.0-58-amd64); when the
#                       archive no longer has it, the newest 6.1.0-N-amd64 is used
#   HIL_VNG_VERSION     virtme-ng version from PyPI (default 1.42)
#   HIL_PYTHON          python used for the venv (default /usr/bin/python3)
#
# Output: $CACHE/env, a shell fragment (KVER=, VMLINUZ=, VNG=) that
# run-in-guest.sh sources.
set -euo pipefail

CACHE="${HIL_CACHE:-/var/cache/hil-rig}/vcan"
WANT_KVER="${HIL_VCAN_KERNEL:-6.1.0-58-amd64}"
VNG_VERSION="${HIL_VNG_VERSION:-1.42}"
PY="${HIL_PYTHON:-/usr/bin/python3}"
APT_PKGS=(qemu-system-x86 kmod can-utils iproute2 busybox-static python3-venv)

export DEBIAN_FRONTEND=noninteractive
APT_OPTS=(-q -o DPkg::Lock::Timeout=300)
APT_UPDATED=0

log() { printf '[vcan-setup] %s\n' "$*" >&2; }
die() {
    log "ERROR: $*"
    exit 1
}

now() { date +%s.%N; }
T_ALL=$(now)
T_STEP=$T_ALL
# awk (not bc) for the float maths: bc is not on a fresh machine.
step_done() { # $1 = step name
    local t
    t=$(now)
    awk -v a="$T_STEP" -v b="$t" -v n="$1" 'BEGIN { printf "[vcan-setup] step %-8s %6.1f s\n", n, b - a }' >&2
    T_STEP=$t
}

[[ $(id -u) -eq 0 ]] || die "run as root (apt-get, /lib/modules)"

mkdir -p "$CACHE"
# Two CI jobs setting up at once would race on apt and the unpack dirs.
exec 9>"$CACHE/.lock"
flock 9

# apt-get update only when the lists are missing, or a package we need has no
# candidate (lists stale or absent); at most once per run.
apt_update_once() {
    if [[ $APT_UPDATED -eq 0 ]]; then
        log "apt-get update"
        apt-get "${APT_OPTS[@]}" update >&2
        APT_UPDATED=1
    fi
}
has_candidate() { # $1 = package name
    local c
    c=$(apt-cache policy "$1" 2>/dev/null | awk '/Candidate:/ { print $2 }')
    [[ -n $c && $c != "(none)" ]]
}
is_installed() { # $1 = package name
    [[ $(dpkg-query -W -f='${db:Status-Status}' "$1" 2>/dev/null) == installed ]]
}

# ---- step 1: Debian packages -------------------------------------------------
missing=()
for p in "${APT_PKGS[@]}"; do
    is_installed "$p" || missing+=("$p")
done
if [[ ${#missing[@]} -gt 0 ]]; then
    log "installing: ${missing[*]}"
    for p in "${missing[@]}"; do
        has_candidate "$p" || apt_update_once
    done
    # A stale list can name a .deb the mirror has dropped (404): refresh and retry once.
    if ! apt-get "${APT_OPTS[@]}" install -y --no-install-recommends "${missing[@]}" >&2; then
        [[ $APT_UPDATED -eq 0 ]] || die "apt-get install failed"
        apt_update_once
        apt-get "${APT_OPTS[@]}" install -y --no-install-recommends "${missing[@]}" >&2 ||
            die "apt-get install failed"
    fi
else
    log "packages already installed"
fi
step_done packages

# ---- step 2: the guest kernel ----------------------------------------------
# Cache layout: debs/<the .deb>, kernel/<ver>/boot/{vmlinuz,config,System.map}.
# The modules live only in /lib/modules/<ver>/ (virtme-ng looks there); if they
# vanish they are unpacked again from the cached .deb.
# The release used for a wanted one is remembered, so a cached run never asks
# apt and a fallback choice is not re-resolved every time.
choice_file="$CACHE/kernel-choice-$WANT_KVER"
KVER=""
[[ -f $choice_file ]] && KVER=$(<"$choice_file")
if [[ -n $KVER && -f "$CACHE/kernel/$KVER/boot/vmlinuz-$KVER" && -f "/lib/modules/$KVER/modules.dep" ]]; then
    log "kernel $KVER cached"
else
    if [[ -z $KVER ]]; then
        KVER=$WANT_KVER
        has_candidate "linux-image-$KVER" || apt_update_once
        if ! has_candidate "linux-image-$KVER"; then
            # The archive drops old ABI versions: take the newest 6.1.0-N-amd64, by
            # exact name, never a glob (that would download dozens of packages).
            newest=$(apt-cache pkgnames linux-image-6.1.0- |
                grep -E '^linux-image-6\.1\.0-[0-9]+-amd64$' | sort -V | tail -n 1 || true)
            [[ -n $newest ]] || die "no linux-image-6.1.0-*-amd64 in the apt lists"
            KVER=${newest#linux-image-}
            log "linux-image-$WANT_KVER is gone from the archive; using $KVER"
        fi
    fi
    debdir="$CACHE/debs"
    mkdir -p "$debdir" "$CACHE/kernel"
    deb=$(find "$debdir" -maxdepth 1 -name "linux-image-${KVER}_*.deb" -print -quit)
    if [[ -z $deb ]]; then
        log "downloading linux-image-$KVER"
        # apt-get download writes into the cwd; as root it warns that the download
        # is unsandboxed, which is harmless.
        if ! (cd "$debdir" && apt-get "${APT_OPTS[@]}" download "linux-image-$KVER" >&2); then
            [[ $APT_UPDATED -eq 0 ]] || die "apt-get download linux-image-$KVER failed"
            apt_update_once
            (cd "$debdir" && apt-get "${APT_OPTS[@]}" download "linux-image-$KVER" >&2) ||
                die "apt-get download linux-image-$KVER failed"
        fi
        deb=$(find "$debdir" -maxdepth 1 -name "linux-image-${KVER}_*.deb" -print -quit)
        [[ -n $deb ]] || die "download produced no .deb for linux-image-$KVER"
    fi
    log "unpacking $(basename "$deb")"
    tmp="$CACHE/kernel/.unpack-$KVER"
    rm -rf "$tmp"
    dpkg -x "$deb" "$tmp"
    [[ -f "$tmp/boot/vmlinuz-$KVER" ]] || die "no boot/vmlinuz-$KVER in $deb"
    # Bookworm packages ship lib/modules; newer ones usr/lib/modules.
    moddir="$tmp/lib/modules/$KVER"
    [[ -d $moddir ]] || moddir="$tmp/usr/lib/modules/$KVER"
    [[ -d $moddir ]] || die "no modules for $KVER in $deb"
    log "installing modules to /lib/modules/$KVER and running depmod"
    mkdir -p /lib/modules
    rm -rf "/lib/modules/$KVER"
    # Same filesystem as the cache in the default layout: mv is instant; it
    # falls back to copying otherwise.
    mv "$moddir" "/lib/modules/$KVER"
    depmod "$KVER"
    rm -rf "$CACHE/kernel/$KVER"
    mkdir -p "$CACHE/kernel/$KVER"
    mv "$tmp/boot" "$CACHE/kernel/$KVER/boot"
    rm -rf "$tmp"
    printf '%s\n' "$KVER" >"$choice_file"
fi
VMLINUZ="$CACHE/kernel/$KVER/boot/vmlinuz-$KVER"
step_done kernel

# ---- step 3: virtme-ng in its own venv ---------------------------------------
venv="$CACHE/venv"
stamp="$venv/.virtme-ng-$VNG_VERSION"
if [[ -f $stamp && -x "$venv/bin/vng" ]]; then
    log "virtme-ng $VNG_VERSION cached"
else
    log "creating venv with virtme-ng==$VNG_VERSION"
    rm -rf "$venv"
    "$PY" -m venv "$venv"
    "$venv/bin/pip" install -q --disable-pip-version-check "virtme-ng==$VNG_VERSION" >&2
    touch "$stamp"
fi
step_done venv

# ---- result -----------------------------------------------------------------
cat >"$CACHE/env.tmp" <<EOF
# Written by scripts/vcan/setup.sh; sourced by run-in-guest.sh.
KVER=$KVER
VMLINUZ=$VMLINUZ
VNG=$venv/bin/vng
EOF
mv "$CACHE/env.tmp" "$CACHE/env"
T_STEP=$T_ALL
step_done total
log "ready: kernel $KVER, $venv/bin/vng (config in $CACHE/env)"
