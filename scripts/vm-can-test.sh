#!/usr/bin/env bash
# The real-kernel CAN test: boots a small Linux VM (qemu, software
# emulation) with vcan0 and vcan1, runs can-io and the simulated Exo-H3 as
# two processes over real SocketCAN inside it, and judges from outside, from
# the VM's serial console: the 100 Hz chain ran, commands and telemetry
# crossed the kernel, a pulled interface put can-io in the safe state, and
# malformed frames injected with a raw socket were survived.
#
# Why a VM: the build machines' kernel has no CAN support, so vcan cannot be
# created on the host. The guest kernel is Debian's generic one (the cloud
# flavour has no CAN), unpacked, never installed.
#
# Idempotent; downloads and the kernel are cached under target/vm/. The full
# serial log is kept in target/vm/serial-<kernel flavour>.log.
#
# Environment:
#   TANDEM_VM_TIMEOUT  seconds before qemu is killed (default 240)
#   TANDEM_VM_ACCEL    qemu accelerator options (default TCG: this machine's
#                      /dev/kvm runs only specially built guest kernels)
#   TANDEM_VM_PROFILE  cargo profile of the binaries (default release: the
#                      guest is emulated, and release code keeps up with the
#                      1 kHz loop there; debug is for a quick iteration)
#   TANDEM_VM_NO_BUILD=1  use the binaries already built
#   TANDEM_VM_KERNEL   generic (default: Debian's linux-image-amd64) or rt
#                      (Debian's PREEMPT_RT linux-image-rt-amd64, the lab PC's
#                      kernel: the guest then also shows tandem doctor calling
#                      it realtime and the services holding SCHED_FIFO)
#
# Latency under TCG: the guest's CPUs are emulated, several times slower
# than the host and with timer wake-ups that depend on the host's load, so
# the chain latency it reports (over SocketCAN, vcan) says that the path
# works and what it costs in emulation; it is no figure of a lab PC.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
VM=$ROOT/target/vm
TIMEOUT=${TANDEM_VM_TIMEOUT:-240}
PROFILE=${TANDEM_VM_PROFILE:-release}
ACCEL=${TANDEM_VM_ACCEL:-"-accel tcg,thread=multi -cpu max"}
FLAVOUR=${TANDEM_VM_KERNEL:-generic}
case $FLAVOUR in
    generic) KERNEL_META=linux-image-amd64 ;; # not linux-image-cloud-amd64: no CONFIG_CAN there
    rt) KERNEL_META=linux-image-rt-amd64 ;;
    *) echo "vm-can-test: error: TANDEM_VM_KERNEL=$FLAVOUR is not known; use generic or rt" >&2; exit 2 ;;
esac
# Load order matters: can-raw and can-dev need can, vcan needs can-dev's netlink.
MODULES=(net/can/can net/can/can-raw drivers/net/can/dev/can-dev drivers/net/can/vcan)
# The services `tandem run --sim` starts, the CLI and the injector.
PACKAGES=(tandem tandem-can-io tandem-sim-service tandem-imu-ingest tandem-trajectory
    tandem-impedance tandem-wecc tandem-e2e)
BINARIES=(tandem tandem-can-io tandem-sim tandem-imu-ingest tandem-trajectory
    tandem-impedance tandem-wecc tandem-can-inject)

say() { echo "vm-can-test: $*" >&2; }
die() { echo "vm-can-test: error: $*" >&2; exit 1; }

sudo=""
if [ "$(id -u)" != 0 ] && command -v sudo >/dev/null; then sudo=sudo; fi

# --- host packages (apt-get update only when something is missing) ---
need=()
for p in qemu-system-x86 busybox-static cpio; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || need+=("$p")
done
if [ ${#need[@]} -gt 0 ]; then
    if [ "$(id -u)" != 0 ] && [ -z "$sudo" ]; then
        die "missing Debian packages ${need[*]}; install them as root: apt-get install -y ${need[*]}"
    fi
    say "installing ${need[*]}"
    $sudo apt-get update -qq >/dev/null
    $sudo env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null \
        || die "apt-get could not install ${need[*]}; run: apt-get update && apt-get install -y ${need[*]}"
fi
BUSYBOX=$(command -v busybox || true)
[ -n "$BUSYBOX" ] || BUSYBOX=/bin/busybox
[ -x "$BUSYBOX" ] || die "busybox not found after installing busybox-static; run: apt-get install -y busybox-static"
ldd "$BUSYBOX" >/dev/null 2>&1 \
    && die "$BUSYBOX is dynamically linked; the guest needs the static one: apt-get install -y busybox-static"

# --- guest kernel: vmlinuz and the four CAN modules, nothing installed ---
mkdir -p "$VM"
kpkg=$(apt-cache depends "$KERNEL_META" 2>/dev/null | awk '/Depends: linux-image-/{print $2; exit}')
if [ -z "$kpkg" ]; then
    $sudo apt-get update -qq >/dev/null 2>&1 || true
    kpkg=$(apt-cache depends "$KERNEL_META" 2>/dev/null | awk '/Depends: linux-image-/{print $2; exit}')
fi
[ -n "$kpkg" ] || die "apt does not know $KERNEL_META; add a Debian main source to /etc/apt/sources.list and run apt-get update"
KDIR=$VM/kernel/$kpkg
if [ ! -f "$KDIR/.complete" ]; then
    say "fetching the guest kernel $kpkg (vmlinuz and CAN modules only)"
    # A newer kernel package replaces the cached one of its flavour.
    for old in "$VM"/kernel/*; do
        [ -e "$old" ] || continue
        case $(basename "$old") in
            *-rt-amd64) [ "$FLAVOUR" = rt ] && rm -rf "$old" ;;
            *) [ "$FLAVOUR" = generic ] && rm -rf "$old" ;;
        esac
    done
    rm -rf "$VM/download"
    mkdir -p "$KDIR" "$VM/download"
    # apt-get download as root warns that it cannot drop privileges; harmless.
    (cd "$VM/download" && apt-get download "$kpkg" 2>&1 | grep -v -i unsandboxed || true)
    deb=$(ls "$VM/download"/"${kpkg}"_*.deb 2>/dev/null | head -1)
    [ -n "$deb" ] || die "apt-get download $kpkg failed; check the network and run apt-get update"
    dpkg-deb --fsys-tarfile "$deb" | tar -x -C "$KDIR" --wildcards \
        './boot/vmlinuz-*' './lib/modules/*/kernel/net/can/*' './lib/modules/*/kernel/drivers/net/can/*'
    rm -rf "$VM/download"
    touch "$KDIR/.complete"
fi
KVER=$(ls "$KDIR/lib/modules" | head -1)
VMLINUZ=$KDIR/boot/vmlinuz-$KVER
[ -f "$VMLINUZ" ] || die "no kernel image in $KDIR; remove it and run again: rm -rf $KDIR"

# --- the binaries ---
if [ "${TANDEM_VM_NO_BUILD:-0}" != 1 ]; then
    say "building the $PROFILE binaries"
    pkgs=()
    for p in "${PACKAGES[@]}"; do pkgs+=(-p "$p"); done
    cargo_profile=$PROFILE; [ "$PROFILE" = debug ] && cargo_profile=dev
    cargo build --profile "$cargo_profile" --locked --bins "${pkgs[@]}" >&2
fi
case $PROFILE in dev|debug) BIN=$ROOT/target/debug ;; *) BIN=$ROOT/target/$PROFILE ;; esac
for b in "${BINARIES[@]}"; do
    [ -x "$BIN/$b" ] || die "$BIN/$b is not built; run: cargo build --profile $PROFILE --locked --bins ${PACKAGES[*]/#/-p }"
done

# --- initramfs ---
RFS=$VM/rootfs
rm -rf "$RFS"
mkdir -p "$RFS"/{bin,dev,proc,sys,tmp,etc,mods,opt/tandem/bin,dev/shm}
cp "$BUSYBOX" "$RFS/bin/busybox"
for m in "${MODULES[@]}"; do
    src=$KDIR/lib/modules/$KVER/kernel/$m
    name=$(basename "$m")
    if [ -f "$src.ko" ]; then
        cp "$src.ko" "$RFS/mods/$name.ko"
    elif [ -f "$src.ko.xz" ]; then
        # busybox insmod takes plain modules only.
        xz -dc "$src.ko.xz" > "$RFS/mods/$name.ko"
    elif [ -f "$src.ko.zst" ]; then
        zstd -qdc "$src.ko.zst" > "$RFS/mods/$name.ko"
    else
        die "kernel $KVER has no module $m; remove $KDIR and run again, or pick a kernel with CONFIG_CAN_VCAN=m"
    fi
done
# Dynamically linked binaries, with exactly the shared libraries ldd lists
# (and the loader) at the same paths: simpler than a static glibc build,
# whose NSS lookups (iceoryx2 asks for user names) do not work static.
for b in "${BINARIES[@]}"; do
    cp "$BIN/$b" "$RFS/opt/tandem/bin/$b"
    strip --strip-debug "$RFS/opt/tandem/bin/$b" 2>/dev/null || true
    while read -r lib; do
        [ -n "$lib" ] || continue
        mkdir -p "$RFS$(dirname "$lib")"
        [ -e "$RFS$lib" ] || cp -L "$lib" "$RFS$lib"
    done < <(ldd "$BIN/$b" | awk '$3 ~ /^\// {print $3} $1 ~ /^\/.*ld-linux/ {print $1}')
done
# libnss for the user lookups above; root is the only user in the guest.
for lib in /lib/x86_64-linux-gnu/libnss_files.so.2; do
    [ -e "$lib" ] && mkdir -p "$RFS$(dirname "$lib")" && cp -L "$lib" "$RFS$lib"
done
printf 'root:x:0:0:root:/root:/bin/sh\n' > "$RFS/etc/passwd"
printf 'root:x:0:\n' > "$RFS/etc/group"
printf 'passwd: files\ngroup: files\n' > "$RFS/etc/nsswitch.conf"
mkdir -p "$RFS/etc/tandem"
# The installation's own config; the guest edits the bus names at run time.
cp deploy/config/tandem.toml "$RFS/etc/tandem/tandem.toml"
cp tests/vm/init "$RFS/init"
cp tests/vm/guest-test.sh "$RFS/guest-test.sh"
chmod +x "$RFS/init" "$RFS/guest-test.sh"
(cd "$RFS" && find . -print0 | cpio --null -o -H newc --quiet | gzip -1) > "$VM/initramfs.cpio.gz"

# --- boot and judge ---
LOG=$VM/serial-$FLAVOUR.log
say "booting $KVER ($FLAVOUR) under qemu (at most $TIMEOUT s; log: $LOG)"
set +e
# isa-debug-exit: the guest writes its result to port 0xf4; qemu then exits
# with (value << 1) | 1. panic=-1 turns a kernel panic into a reboot, and
# -no-reboot turns that into an exit.
# shellcheck disable=SC2086
timeout -k 10 "$TIMEOUT" qemu-system-x86_64 $ACCEL -m 1024 -smp 2 \
    -display none -monitor none -serial stdio -no-reboot -nic none \
    -kernel "$VMLINUZ" -initrd "$VM/initramfs.cpio.gz" \
    -append "console=ttyS0 quiet loglevel=3 panic=-1 rdinit=/init" \
    -device isa-debug-exit,iobase=0xf4,iosize=0x04 < /dev/null > "$LOG" 2>&1
qrc=$?
set -e
tr -d '\r' < "$LOG" > "$LOG.tmp" && mv "$LOG.tmp" "$LOG"

fails=0
val() { sed -n "s/^VMTEST $1 //p" "$LOG" | tail -1; }
check() { # name, description, condition (shell test on the value)
    local name=$1 what=$2 cond=$3 v
    v=$(val "$name")
    if [ -n "$v" ] && eval "$cond"; then
        printf '  ok    %-28s %s (%s)\n' "$name" "$what" "$v"
    else
        printf '  FAIL  %-28s %s (got: %s)\n' "$name" "$what" "${v:-nothing}"
        fails=$((fails + 1))
    fi
}
num() { [[ $1 =~ ^[0-9]+$ ]] && [ "$1" -ge "$2" ]; }

echo "vm-can-test: guest kernel $KVER, qemu exit $qrc"
if [ "$qrc" = 124 ] || [ "$qrc" = 137 ]; then
    echo "  FAIL  the VM did not finish within $TIMEOUT s (raise TANDEM_VM_TIMEOUT if the host is loaded); its last lines:"
    tail -15 "$LOG" | sed 's/^/        /'
    fails=$((fails + 1))
fi
check modules_loaded   "can, can-raw, can-dev, vcan loaded"         '[ "$v" = 4 ]'
check vcan_up          "vcan0 and vcan1 up"                          '[ "$v" = "vcan0,vcan1" ]'
check loopback_vcan0   "1000 frames crossed vcan0 socket to socket"  '[ "$v" = 1000/1000 ]'
check loopback_vcan1   "1000 frames crossed vcan1 socket to socket"  '[ "$v" = 1000/1000 ]'
check shm_canio_state  "shared-memory pipeline: can-io active"       '[ "$v" = active ]'
check shm_wecc_cycles  "shared-memory pipeline: 100 Hz chain ran"    'num "$v" 100'
check shm_stop_exit    "shared-memory pipeline stopped cleanly"      '[ "$v" = 0 ]'
if [ "$(val socketcan_backend)" = missing ]; then
    printf '  FAIL  %-28s %s\n' socketcan_backend "tandem run has no --bus socketcan: the SocketCAN backend is not in this build"
    fails=$((fails + 1))
else
    check can_canio_state      "over SocketCAN: can-io active"                 '[ "$v" = active ]'
    check can_wecc_cycles      "over SocketCAN: 100 Hz chain ran"              'num "$v" 100'
    check can_vcan0_rx         "kernel: frames received on vcan0 during run"   'num "$v" 1000'
    check can_vcan1_rx         "kernel: frames received on vcan1 during run"   'num "$v" 1000'
    check sniff_vcan0_telemetry "vcan0 carried telemetry (IDs 50-59) in 1 s"  'num "$v" 1'
    check sniff_vcan0_commands "vcan0 carried commands (IDs 70-85) in 1 s"     'num "$v" 1'
    check sniff_vcan1_telemetry "vcan1 carried telemetry (IDs 50-59) in 1 s"  'num "$v" 1'
    check sniff_vcan1_commands "vcan1 carried commands (IDs 70-85) in 1 s"     'num "$v" 1'
    check down_canio_state     "vcan1 down: can-io safe"                       '[ "$v" = safe ]'
    check down_canio_faults    "vcan1 down: reason bus_error"                  '[[ $v == *bus_error* ]]'
    check up_canio_state       "vcan1 up again: can-io active"                 '[ "$v" = active ]'
    check up_recovery          "recovered without an operator resume"          '[ "$v" = by_itself ]'
    check inject_total         "malformed frames injected on vcan0 + vcan1"   'num "$v" 10000'
    check inject_canio_alive   "can-io survived the injection"                 '[ "$v" = yes ]'
    check inject_canio_state   "after the injection: can-io active"            '[ "$v" = active ]'
    check inject_rejected_rise "can-io counted the malformed frames"           'num "$v" 1'
    check angles_outcome       "impossible angles ignored, no ROM latch"        '[ "$v" = ignored ]'
    check angles_rejected_rise "impossible angles counted as rejected"          '[ "$v" -gt 0 ]'
    check angles_canio_state   "after them: can-io active"                      '[ "$v" = active ]'
    check stop_exit            "tandem run stopped cleanly on SIGINT"          '[ "$v" = 0 ]'
    # Reported, not judged: emulated CPUs (see the header).
    echo "  info  can_chain_latency            over SocketCAN (vcan) under TCG, state published → duty on the bus: $(val can_chain_latency)"
    echo "  info  can_estop_latency            e-stop published → stop frame on the bus under TCG: $(val can_estop_latency)"
fi
if [ "$FLAVOUR" = rt ]; then
    check doctor_kernel    "tandem doctor: the kernel is PREEMPT_RT"       '[ "$v" = PASS ]'
    check canio_fifo       "can-io held SCHED_FIFO, pinned, memory locked"  '[ "$v" = complete ]'
fi
result=$(sed -n 's/^VMTEST-RESULT //p' "$LOG" | tail -1)
if [ "$result" != ok ]; then
    echo "  FAIL  guest result: ${result:-none (the guest did not finish)}; qemu exit $qrc"
    fails=$((fails + 1))
elif [ "$qrc" != 1 ]; then
    # isa-debug-exit makes qemu exit (rc << 1) | 1: 1 is the guest's 0.
    echo "  FAIL  the serial log says ok but qemu exited $qrc, not 1 (guest status 0 through isa-debug-exit)"
    fails=$((fails + 1))
fi
if [ "$fails" -gt 0 ]; then
    echo "vm-can-test: $fails check(s) failed; the guest's own lines (VMTEST, errors) are in $LOG" >&2
    grep -E '^(VMTEST|error|vm-guest)' "$LOG" | tail -40 >&2 || true
    exit 1
fi
echo "vm-can-test: all checks passed"
