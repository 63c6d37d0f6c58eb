#!/usr/bin/env bash
# run-in-vm.sh: run a command on a real SocketCAN bus (vcan0), in a tiny VM when the host kernel
# has no CAN support, natively when it has.
#
# Usage:
#   run-in-vm.sh [OPTIONS] -- COMMAND [ARG...]
#
# Options:
#   --copy PATH       copy a file or directory into the command's working directory (under its
#                     base name); repeatable. ELF files (also inside directories) bring their
#                     shared libraries and the dynamic loader, found with ldd.
#   --out DIR         host directory the command can write results into: inside, its path is in
#                     $OUT_DIR (a 9p share in the VM, DIR itself natively). Created if missing.
#   --env NAME=VALUE  set a variable in the command's environment; repeatable.
#   --timeout S       give up after S seconds (default 300): the VM is killed, exit status 124.
#   --mem MB          VM memory (default 1024).    --smp N   VM CPUs (default 2).
#   --force-vm        boot the VM even on a host that has vcan.
#   --no-strip        copy ELF files as they are (default: debug info stripped in the VM copy,
#                     which keeps the initramfs small; symbols stay, so backtraces name functions).
#   --console FILE    keep the VM's serial console (kernel and init messages) in FILE.
#   --keep            keep the VM's scratch directory (initramfs, console log) and say where.
#   --no-lock         do not wait for other runs (by default runs take turns: they share vcan0
#                     natively, and the machine's CPUs, which real-time checks need, in the VM).
#   --check           only say whether a command could run here (natively or in the VM) and
#                     exit 0, or list what is missing and exit 125. No COMMAND needed.
#   -v, --verbose     show the VM's console on stderr as it boots.
#   -h, --help        this text.
#
# Inside, the command runs as root in its working directory (the copied files; also first in
# PATH), with vcan0 up (txqueuelen 1000), the CAN modules (can, can-raw, can-gw, can-bcm,
# can-dev, vcan) loaded, busybox, iproute2's ip and can-utils (candump, canplayer, cangen,
# cansend, canbusload, cangw, ...) on PATH, /proc /sys /dev /tmp mounted, stdin /dev/null, and
# the wall clock set from the host's. Its stdout and stderr come back on this script's stdout and
# stderr as it runs (each over its own serial port), and this script exits with its exit status.
# Failures of the runner itself say "run-in-vm: ERROR" and exit 125 (VM died, no status came
# back) or 124 (timeout).
#
# How it works (VM): a stock Debian kernel (installed by tools/install-test-deps.sh into
# $BEACON_DR_CACHE/kernel/current) boots under qemu-system-x86_64 -accel tcg (no KVM needed) with
# an initramfs of two concatenated cpio archives: a cached base (busybox, modules, can-utils, ip,
# /init) and one per run (the copied files and the command). /init prints a marker line with the
# exit status on the console (ttyS0) and powers off. Boot to the command takes about 3 s.
#
# Environment: BEACON_DR_CACHE (default ~/.cache/beacon-dr), BEACON_DR_KERNEL (an unpacked
# kernel package tree; default $BEACON_DR_CACHE/kernel/current), QEMU (default qemu-system-x86_64).
set -euo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
SELF="$HERE/$(basename "${BASH_SOURCE[0]}")"
CACHE="${BEACON_DR_CACHE:-${XDG_CACHE_HOME:-$HOME/.cache}/beacon-dr}"
KTREE="${BEACON_DR_KERNEL:-$CACHE/kernel/current}"
QEMU="${QEMU:-qemu-system-x86_64}"

timeout_s=300 mem=1024 smp=2 force_vm=0 strip=1 keep=0 verbose=0 console_copy="" out_dir="" check=0 lock=1
copies=() envs=()

say() { printf 'run-in-vm: %s\n' "$*" >&2; }
die() { printf 'run-in-vm: ERROR: %s\n' "$*" >&2; exit 125; }
usage() { sed -n '2,/^set -euo/{/^set -euo/d;s/^# \{0,1\}//;p}' "$SELF"; }

while [ $# -gt 0 ]; do
    case "$1" in
    --copy) copies+=("$2"); shift 2 ;;
    --out) out_dir="$2"; shift 2 ;;
    --env) [[ "$2" == [A-Za-z_]*=* ]] || die "--env wants NAME=VALUE, got '$2'"; envs+=("$2"); shift 2 ;;
    --timeout) timeout_s="$2"; shift 2 ;;
    --mem) mem="$2"; shift 2 ;;
    --smp) smp="$2"; shift 2 ;;
    --force-vm) force_vm=1; shift ;;
    --no-strip) strip=0; shift ;;
    --console) console_copy="$2"; shift 2 ;;
    --keep) keep=1; shift ;;
    --check) check=1; shift ;;
    --no-lock) lock=0; shift ;;
    -v | --verbose) verbose=1; shift ;;
    -h | --help) usage; exit 0 ;;
    --) shift; break ;;
    *) usage >&2; die "unknown option '$1' (the command goes after --)" ;;
    esac
done
[ $# -gt 0 ] || [ "$check" = 1 ] || { usage >&2; die "no command given (after --)"; }
[[ "$timeout_s" =~ ^[0-9]+$ ]] || die "--timeout wants whole seconds"
for c in "${copies[@]}"; do [ -e "$c" ] || die "--copy $c: no such file or directory"; done
if [ -n "$out_dir" ]; then mkdir -p "$out_dir" && out_dir="$(cd "$out_dir" && pwd)"; fi

# Quote a word for a POSIX shell (busybox ash reads the command file inside the VM).
shq() { printf "'%s'" "${1//\'/\'\\\'\'}"; }

# One run at a time on this machine (see --no-lock). The lock is released when we exit.
take_turn() {
    [ "$lock" = 1 ] && command -v flock >/dev/null 2>&1 || return 0
    local f="${TMPDIR:-/tmp}/beacon-dr-run-in-vm.lock"
    exec 9>>"$f"
    if ! flock -n 9; then
        say "waiting for another run-in-vm.sh to finish ($f)"
        flock 9
    fi
}

host_has_vcan() {
    [ -d /sys/module/vcan ] && return 0
    local probe="bdrprobe$$"
    if ip link add dev "$probe" type vcan 2>/dev/null; then
        ip link del dev "$probe" 2>/dev/null || true
        return 0
    fi
    return 1
}

# --------------------------------------------------------------------------------------------
# Native: the host has vcan.
# --------------------------------------------------------------------------------------------
run_native() {
    "$HERE/setup-vcan.sh" vcan0
    local work
    work="$(mktemp -d "${TMPDIR:-/tmp}/run-in-vm.native.XXXXXX")"
    for c in "${copies[@]}"; do cp -a "$c" "$work/"; done
    say "native run in $work (host has vcan)"
    local status=0
    (
        cd "$work"
        export PATH="$work:$PATH"
        [ -n "$out_dir" ] && export OUT_DIR="$out_dir"
        for e in "${envs[@]}"; do export "${e?}"; done
        exec timeout --kill-after=5 "$timeout_s" "$@" </dev/null 9>&-
    ) || status=$?
    [ "$keep" = 1 ] && say "kept $work" || rm -rf "$work"
    if [ "$status" = 124 ]; then say "ERROR: TIMEOUT: the command ran longer than ${timeout_s}s"; fi
    exit "$status"
}

if [ "$force_vm" = 0 ] && host_has_vcan; then
    if [ "$check" = 1 ]; then say "ready: this host has vcan, commands run natively"; exit 0; fi
    take_turn
    run_native "$@"
fi

# --------------------------------------------------------------------------------------------
# VM: prerequisites
# --------------------------------------------------------------------------------------------
missing=()
command -v "$QEMU" >/dev/null 2>&1 || missing+=("$QEMU (apt: qemu-system-x86)")
[ -x /bin/busybox ] && file_is_static=$(LC_ALL=C ldd /bin/busybox 2>&1 | grep -c 'not a dynamic' || true) || file_is_static=0
[ "$file_is_static" = 1 ] || missing+=("a static /bin/busybox (apt: busybox-static)")
command -v candump >/dev/null 2>&1 || missing+=("candump (apt: can-utils)")
command -v cpio >/dev/null 2>&1 || missing+=("cpio")
command -v modinfo >/dev/null 2>&1 || missing+=("modinfo (apt: kmod)")
ls "$KTREE"/boot/vmlinuz-* >/dev/null 2>&1 || missing+=("a Debian kernel in $KTREE")
if [ "${#missing[@]}" -gt 0 ]; then
    die "this host has no vcan and the VM cannot start: missing ${missing[*]}. Run tools/install-test-deps.sh"
fi
VMLINUZ="$(ls "$KTREE"/boot/vmlinuz-* | head -n1)"
KREL="${VMLINUZ##*/vmlinuz-}"
MODROOT="$KTREE/lib/modules/$KREL"
[ -d "$MODROOT/kernel" ] || die "no modules in $MODROOT. Run tools/install-test-deps.sh"
if [ "$check" = 1 ]; then say "ready: no vcan here, commands run in the VM ($KREL, $QEMU)"; exit 0; fi
take_turn

# Under TCG the bzImage's own xz decompressor takes ~7 s. The uncompressed ELF vmlinux boots
# straight through its PVH entry point instead (qemu's -kernel takes such an ELF), so it is
# extracted once and cached; when that fails the bzImage is used as it is.
kernel_image() {
    local v="$CACHE/kernel/vmlinux-$KREL" magic off
    if [ ! -s "$v" ] && [ ! -e "$v.none" ]; then
        mkdir -p "$CACHE/kernel"
        for magic in '\xfd7zXZ\x00:xz -dc' '\x28\xb5\x2f\xfd:zstd -qdc' '\x1f\x8b\x08\x00:gzip -dc'; do
            off="$(LC_ALL=C grep -obUaP "${magic%%:*}" "$VMLINUZ" 2>/dev/null | head -n1 | cut -d: -f1)"
            [ -n "$off" ] || continue
            tail -c +$((off + 1)) "$VMLINUZ" | ${magic#*:} >"$v.tmp.$$" 2>/dev/null || true
            if is_elf "$v.tmp.$$" && LC_ALL=C readelf -n "$v.tmp.$$" 2>/dev/null | grep -q 'Xen'; then
                mv "$v.tmp.$$" "$v"
                break
            fi
        done
        rm -f "$v.tmp.$$"
        [ -s "$v" ] || : >"$v.none"
    fi
    if [ -s "$v" ]; then echo "$v"; else echo "$VMLINUZ"; fi
}

scratch="$(mktemp -d "${TMPDIR:-/tmp}/run-in-vm.XXXXXX")"
qemu_pid=""
cleanup() {
    [ -n "$qemu_pid" ] && kill "$qemu_pid" 2>/dev/null || true
    if [ "$keep" = 1 ]; then say "kept $scratch"; else rm -rf "$scratch"; fi
}
trap cleanup EXIT
trap 'exit 130' INT TERM

# Copy FILE into the tree ROOT at its own absolute path, following symlinks.
put_abs() { mkdir -p "$1$(dirname "$2")" && cp -L "$2" "$1$2"; }

is_elf() { [ -f "$1" ] && [ "$(head -c 4 "$1" 2>/dev/null | od -An -c | tr -d ' ')" = '177ELF' ]; }

# The shared libraries and the loader of an ELF file, one absolute path per line.
elf_libs() {
    LC_ALL=C ldd "$1" 2>/dev/null | awk '
        /=> \// { print $3; next }
        /^[ \t]*\/[^ ]+ \(0x/ { print $1 }'
}

# Copy the libraries of every ELF file under $2 (file or dir) into root $1.
put_libs_of() {
    local root="$1" f lib
    while IFS= read -r -d '' f; do
        is_elf "$f" || continue
        while IFS= read -r lib; do
            [ -e "$root$lib" ] || put_abs "$root" "$lib"
        done < <(elf_libs "$f")
    done < <(find "$2" -type f -print0)
}

# Kernel modules NAME... and their dependencies, dependencies first, as paths.
declare -A modpath=() modseen=()
modorder=()
index_modules() {
    local p n
    while IFS= read -r p; do
        n="${p##*/}"; n="${n%.ko*}"; n="${n//-/_}"
        modpath[$n]="$p"
    done < <(find "$MODROOT/kernel" -name '*.ko*')
}
add_module() {
    local n="${1//-/_}" dep
    [ -n "${modseen[$n]:-}" ] && return 0
    modseen[$n]=1
    if [ -z "${modpath[$n]:-}" ]; then
        grep -q "/${n//_/[-_]}\.ko" "$MODROOT/modules.builtin" 2>/dev/null && return 0
        die "kernel module $n not found in $MODROOT"
    fi
    for dep in $(modinfo -F depends "${modpath[$n]}" | tr ',' ' '); do add_module "$dep"; done
    modorder+=("${modpath[$n]}")
}

# --------------------------------------------------------------------------------------------
# The base initramfs (cached): busybox, modules, ip, can-utils, /init.
# --------------------------------------------------------------------------------------------
CAN_UTILS=(candump canplayer cangen cansend canbusload cangw cansniffer cansequence log2asc log2long asc2log canfdtest)
MODULES=(can can-raw can-gw can-bcm can-dev vcan virtio_pci 9pnet_virtio 9p)

base_key() {
    {
        sha256sum "$SELF" | cut -d' ' -f1
        echo "$KREL $(stat -c %Y "$VMLINUZ")"
        dpkg-query -W busybox-static can-utils iproute2 libc6 2>/dev/null || true
        sha256sum /bin/busybox "$(command -v ip)" "$(command -v bash)" "$(readlink -f "$(command -v awk)")" 2>/dev/null | cut -d' ' -f1
    } | sha256sum | cut -c1-16
}

write_init() {
    # /init of the VM. Kept plain POSIX sh for busybox ash.
    cat >"$1" <<'INIT'
#!/bin/busybox sh
/bin/busybox mkdir -p /proc /sys /dev /tmp /run /sbin /usr/sbin /usr/bin
/bin/busybox --install -s /bin
# busybox ash runs its own applets before PATH (its `ip` cannot make vcan links): commands run
# under bash, which is also /bin/sh here.
/bin/busybox ln -sf bash /bin/sh
# `#!/usr/bin/env bash` scripts
[ -e /usr/bin/env ] || /bin/busybox ln -s /bin/busybox /usr/bin/env
export PATH=/usr/local/bin:/usr/bin:/usr/sbin:/bin:/sbin HOME=/root TERM=dumb
mount -t proc proc /proc
mount -t sysfs sysfs /sys
mount -t devtmpfs devtmpfs /dev 2>/dev/null
mkdir -p /dev/pts /dev/shm && mount -t devpts devpts /dev/pts && mount -t tmpfs tmpfs /dev/shm
mount -t tmpfs tmpfs /tmp
mount -t tmpfs tmpfs /run

arg() { sed -n "s/.*\<$1=\([^ ]*\).*/\1/p" /proc/cmdline; }
nonce="$(arg beacon_nonce)"
finish() {
    echo "@@beacon-dr-vm:$nonce:exit=$1@@" >/dev/console
    sync
    poweroff -f
    sleep 10
}

# Wall clock: the host's epoch at qemu start plus the time since the kernel started.
epoch="$(arg beacon_epoch)"
if [ -n "$epoch" ]; then
    up="$(cut -d. -f1 /proc/uptime)"
    date -u -s "@$((epoch + up))" >/dev/null
fi

for m in $(cat /etc/beacon-modules); do
    insmod "$m" || { echo "init: insmod $m failed" >/dev/console; finish 125; }
done
/usr/bin/ip link set lo up
/usr/bin/ip link add dev vcan0 type vcan && /usr/bin/ip link set dev vcan0 txqueuelen 1000 \
    && /usr/bin/ip link set dev vcan0 up \
    || { echo "init: cannot create vcan0" >/dev/console; finish 125; }

if grep -q beacon_out=1 /proc/cmdline; then
    mkdir -p /out
    mount -t 9p -o trans=virtio,version=9p2000.L,msize=262144 out /out \
        || { echo "init: cannot mount the 9p share" >/dev/console; finish 125; }
fi

# The command's stdout and stderr: their own serial ports, raw (no \n -> \r\n).
exec 3>/dev/ttyS1 4>/dev/ttyS2
stty -F /dev/ttyS1 raw -echo 115200
stty -F /dev/ttyS2 raw -echo 115200
echo "@@beacon-dr-vm:$nonce:start@@" >/dev/console
cd /work
/bin/bash /work/.vm-command </dev/null >&3 2>&4 3>&- 4>&-
status=$?
# Closing a tty waits until its output has gone out of the port.
exec 3>&- 4>&-
finish "$status"
INIT
    chmod 755 "$1"
}

build_base() {
    local out="$1" root="$scratch/base"
    rm -rf "$root"
    mkdir -p "$root"/{bin,sbin,usr/bin,usr/sbin,etc,lib/modules,proc,sys,dev,tmp,work,root}
    cp /bin/busybox "$root/bin/busybox"
    write_init "$root/init"
    # iproute2's ip: busybox's cannot create vcan links.
    local ipbin
    ipbin="$(command -v ip)"
    cp -L "$ipbin" "$root/usr/bin/ip"
    cp -L "$(command -v bash)" "$root/bin/bash"
    # the host's awk (mawk/gawk): busybox's has no math (sqrt, ^), and the same awk inside and
    # outside keeps scripts honest
    cp -L "$(command -v awk)" "$root/usr/bin/awk"
    put_libs_of "$root" "$root/usr/bin"
    put_libs_of "$root" "$root/bin"
    local u p
    for u in "${CAN_UTILS[@]}"; do
        p="$(command -v "$u" 2>/dev/null)" || continue
        cp -L "$p" "$root/usr/bin/$u"
    done
    put_libs_of "$root" "$root/usr/bin"
    cp "$HERE/setup-vcan.sh" "$root/usr/bin/setup-vcan.sh"
    index_modules
    for u in "${MODULES[@]}"; do add_module "$u"; done
    : >"$root/etc/beacon-modules"
    for p in "${modorder[@]}"; do
        local dst="/lib/modules/${p##*/}"
        case "$p" in
        *.ko.xz) xz -dc "$p" >"$root${dst%.xz}"; dst="${dst%.xz}" ;;
        *.ko.zst) zstd -qdc "$p" >"$root${dst%.zst}"; dst="${dst%.zst}" ;;
        *.ko.gz) gzip -dc "$p" >"$root${dst%.gz}"; dst="${dst%.gz}" ;;
        *) cp "$p" "$root$dst" ;;
        esac
        echo "$dst" >>"$root/etc/beacon-modules"
    done
    echo "root:x:0:0:root:/root:/bin/sh" >"$root/etc/passwd"
    echo "root:x:0:" >"$root/etc/group"
    (cd "$root" && find . -mindepth 1 | LC_ALL=C sort | cpio -o -H newc -R 0:0 --quiet) >"$out.tmp.$$"
    mv "$out.tmp.$$" "$out"
}

mkdir -p "$CACHE/initramfs"
base="$CACHE/initramfs/base-$(base_key).cpio"
if [ ! -s "$base" ]; then
    say "building the base initramfs ($KREL) into $base"
    build_base "$base"
    # keep only the newest few
    ls -t "$CACHE"/initramfs/base-*.cpio 2>/dev/null | tail -n +4 | xargs -r rm -f
fi

# --------------------------------------------------------------------------------------------
# The per-run initramfs: the copied files, their libraries, the command.
# --------------------------------------------------------------------------------------------
run_root="$scratch/run"
mkdir -p "$run_root/work"
for c in "${copies[@]}"; do
    cp -a "$c" "$run_root/work/"
done
put_libs_of "$run_root" "$run_root/work"
if [ "$strip" = 1 ] && command -v objcopy >/dev/null 2>&1; then
    while IFS= read -r -d '' f; do
        is_elf "$f" && objcopy --strip-debug "$f" 2>/dev/null || true
    done < <(find "$run_root/work" -type f -print0)
fi
{
    echo "export PATH=/work:\$PATH"
    [ -n "$out_dir" ] && echo "export OUT_DIR=/out"
    for e in "${envs[@]}"; do echo "export ${e%%=*}=$(shq "${e#*=}")"; done
    printf '%s' "exec"
    for a in "$@"; do printf ' %s' "$(shq "$a")"; done
    echo
} >"$run_root/work/.vm-command"
(cd "$run_root" && find . -mindepth 1 | LC_ALL=C sort | cpio -o -H newc -R 0:0 --quiet) >"$scratch/run.cpio"
cat "$base" "$scratch/run.cpio" >"$scratch/initrd.cpio"

# --------------------------------------------------------------------------------------------
# Boot.
# --------------------------------------------------------------------------------------------
nonce="$(date +%s%N)$$$RANDOM"
console="$scratch/console.log"
: >"$console" && : >"$scratch/stdout" && : >"$scratch/stderr"
append="console=ttyS0 quiet panic=-1 mitigations=off rdinit=/init beacon_epoch=$(date +%s) beacon_nonce=$nonce"
qemu_args=(-accel tcg -m "$mem" -smp "$smp" -nodefaults -no-user-config -display none -no-reboot
    -kernel "$(kernel_image)" -initrd "$scratch/initrd.cpio"
    -serial "file:$console" -serial "file:$scratch/stdout" -serial "file:$scratch/stderr")
if [ -n "$out_dir" ]; then
    qemu_args+=(-virtfs "local,path=$out_dir,mount_tag=out,security_model=none,id=out")
    append="$append beacon_out=1"
fi
t0="$(date +%s.%N)"
"$QEMU" "${qemu_args[@]}" -append "$append" </dev/null >"$scratch/qemu.out" 2>&1 9>&- &
qemu_pid=$!

# Stream the command's output while the VM runs.
tail -q -s 0.1 -n +1 --pid="$qemu_pid" -F "$scratch/stdout" 2>/dev/null &
tail_out=$!
tail -q -s 0.1 -n +1 --pid="$qemu_pid" -F "$scratch/stderr" >&2 2>/dev/null &
tail_err=$!
tail_con=""
if [ "$verbose" = 1 ]; then
    tail -q -s 0.1 -n +1 --pid="$qemu_pid" -F "$console" >&2 2>/dev/null &
    tail_con=$!
fi

timed_out=0
deadline=$(($(date +%s) + timeout_s))
while kill -0 "$qemu_pid" 2>/dev/null; do
    if [ "$(date +%s)" -ge "$deadline" ]; then
        timed_out=1
        kill "$qemu_pid" 2>/dev/null || true
        sleep 1
        kill -9 "$qemu_pid" 2>/dev/null || true
        break
    fi
    sleep 0.2
done
qemu_status=0
wait "$qemu_pid" 2>/dev/null || qemu_status=$?
qemu_pid=""
wait "$tail_out" "$tail_err" ${tail_con:+"$tail_con"} 2>/dev/null || true
t1="$(date +%s.%N)"
[ -n "$console_copy" ] && cp "$console" "$console_copy"

show_console() {
    say "---- last lines of the VM console ----"
    tail -n 40 "$console" | tr -d '\r' >&2
    [ -s "$scratch/qemu.out" ] && { say "---- qemu said ----"; cat "$scratch/qemu.out" >&2; }
}
if [ "$timed_out" = 1 ]; then
    say "ERROR: TIMEOUT: the VM ran longer than ${timeout_s}s and was killed"
    show_console
    exit 124
fi
status="$(tr -d '\r' <"$console" | sed -n "s/.*@@beacon-dr-vm:$nonce:exit=\([0-9]*\)@@.*/\1/p" | tail -n1)"
if [ -z "$status" ]; then
    say "ERROR: the VM stopped (qemu status $qemu_status) without reporting the command's exit status"
    show_console
    exit 125
fi
say "VM run took $(awk -v a="$t0" -v b="$t1" 'BEGIN{printf "%.1f", b-a}')s; command exit status $status"
exit "$status"
