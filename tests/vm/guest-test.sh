#!/bin/sh
# The CAN test inside the VM (run by tests/vm/init; busybox sh). Prints its
# evidence as `VMTEST <name> <value>` lines on the serial console; the host
# (scripts/vm-can-test.sh) judges them. Exit status 0 when every check
# held here too.
#
# Waits are bounded polls of `tandem status`, never fixed timing
# assumptions: under software emulation the guest runs several times slower
# than the host, and only correctness is judged.
set -u
export PATH=/opt/tandem/bin:/bin
fail=0
vmtest() { echo "VMTEST $1 $2"; }
note() { echo "vm-guest: $*"; }
bad() { note "FAIL: $*"; fail=1; }

# snap: one `tandem status` into /tmp/status.txt (echoed as evidence).
snap() {
    tandem status > /tmp/status.txt 2>&1
    sed 's/^/  | /' /tmp/status.txt
}
# col SERVICE COLUMN: the value in the column headed COLUMN (e.g. state,
# faults, cycles, rejected) of SERVICE's row in the last snapshot. Header
# cells are apart by two spaces or more (a header may hold one space),
# values hold none.
col() {
    awk -v s="$1" -v c="$2" '
        $1 == "service" { n = split($0, h, "  +"); for (i = 1; i <= n; i++) if (h[i] == c) k = i }
        $1 == s && k { print $k }' /tmp/status.txt
}
# has_fault SERVICE FAULT: FAULT is among SERVICE's faults (always, for "").
has_fault() {
    [ -z "$2" ] && return 0
    case ",$(col "$1" faults)," in *",$2,"*) return 0 ;; esac
    return 1
}
# wait_state SERVICE STATE SECONDS [FAULT]: polls until SERVICE reports
# STATE (and, given FAULT, that fault among its faults).
wait_state() {
    end=$(($(date +%s) + $3))
    while :; do
        tandem status > /tmp/status.txt 2>&1
        if [ "$(col "$1" state)" = "$2" ] && has_fault "$1" "${4:-}"; then
            sed 's/^/  | /' /tmp/status.txt
            return 0
        fi
        [ "$(date +%s)" -ge "$end" ] && { sed 's/^/  | /' /tmp/status.txt; return 1; }
        sleep 1
    done
}
stat() { cat "/sys/class/net/$1/statistics/$2"; }
# inject ARGS...: runs the injector, echoes its lines, keeps them in /tmp/inject.txt.
inject() {
    tandem-can-inject "$@" > /tmp/inject.txt 2>&1
    r=$?
    sed 's/^/  | /' /tmp/inject.txt
    return $r
}
injected() { sed -n "s/^INJECT $1 //p" /tmp/inject.txt | tail -1; }
# stop_run PID NAME: SIGINT, bounded wait, exit status as VMTEST NAME.
stop_run() {
    kill -INT "$1" 2>/dev/null
    n=0
    while kill -0 "$1" 2>/dev/null && [ $n -lt 60 ]; do sleep 1; n=$((n + 1)); done
    if kill -0 "$1" 2>/dev/null; then
        kill -KILL "$1"
        vmtest "$2" timeout
        bad "tandem run did not stop within 60 s of SIGINT"
        return
    fi
    wait "$1"
    vmtest "$2" $?
}

note "nproc $(nproc), $(grep MemTotal /proc/meminfo)"
if ! tandem --version > /tmp/version.txt 2>&1; then
    note "FAIL: the tandem binary does not run in the guest: $(cat /tmp/version.txt)"
    exit 1
fi

# 1. The kernel's CAN layer: frames cross each interface socket to socket.
for i in vcan0 vcan1; do
    inject loopback "$i" --frames 1000 || bad "loopback on $i"
    vmtest "loopback_$i" "$(injected loopback_received)/1000"
done

# 2. iceoryx2 works here: the pipeline over its shared-memory bus.
CFG=/tmp/tandem-vcan.toml
# The installation's config with the bus names changed, and the watchdogs
# relaxed: under software emulation the guest stalls for tens of
# milliseconds at a time (can-io's tick lateness p99 ≈ 17 ms, max ≈ 250 ms
# measured here; stage maxima up to 390 ms on the PREEMPT_RT guest), so the
# 20 ms telemetry watchdog fired now and then with no fault on the wire, and
# the supervisor's 300 ms hang detection (and its 2 s startup grace) took a
# stalled or slowly starting service for a hung one (can-io latched
# service_hung, the SocketCAN checks then failed; 3 s was still too short once). Their own
# behaviour is unit- and e2e-tested elsewhere; here a flap would only blur
# which fault the checks see.
sed -e 's/^name = "can0"$/name = "vcan0"/' -e 's/^name = "can1"$/name = "vcan1"/' \
    -e 's/^telemetry_timeout_ms = .*/telemetry_timeout_ms = 300.0/' \
    -e 's/^command_watchdog_cycles = .*/command_watchdog_cycles = 30/' \
    -e 's/^hang_timeout_ms = .*/hang_timeout_ms = 10000/' \
    /etc/tandem/tandem.toml > "$CFG"
if [ "$(grep -c -e '^name = "vcan[01]"$' -e '^telemetry_timeout_ms = 300.0$' -e '^command_watchdog_cycles = 30$' -e '^hang_timeout_ms = 10000$' "$CFG")" != 5 ]; then
    bad "deploy/config/tandem.toml changed shape: expected [[can.bus]] names can0/can1, the [safety] watchdog keys and [supervisor] hang_timeout_ms"
fi
export TANDEM_IPC_PREFIX=vmshm_
tandem run --sim --config "$CFG" > /tmp/shm-run.log 2>&1 &
run=$!
# Active once, then still active after the chain has run a while.
if wait_state can-io active 90 && sleep 3 && wait_state can-io active 30; then
    :
else
    bad "shared-memory pipeline: can-io never became active"
    tail -20 /tmp/shm-run.log
fi
vmtest shm_canio_state "$(col can-io state)"
vmtest shm_wecc_cycles "$(col wecc cycles)"
stop_run "$run" shm_stop_exit
tail -5 /tmp/shm-run.log | sed 's/^/  | /'

# 3. Over SocketCAN: can-io the host end, tandem-sim the device, two
# processes talking through vcan0 and vcan1.
if ! tandem run --help 2>&1 | grep -q -- '--bus'; then
    vmtest socketcan_backend missing
    note "tandem run has no --bus option: the SocketCAN backend is not in this build"
    exit 1
fi
vmtest socketcan_backend present
export TANDEM_IPC_PREFIX=vmcan_
rx0=$(stat vcan0 rx_packets); rx1=$(stat vcan1 rx_packets)
tandem run --sim --bus socketcan --config "$CFG" > /tmp/can-run.log 2>&1 &
run=$!
if wait_state can-io active 90 && sleep 3 && wait_state can-io active 30; then
    :
else
    bad "over SocketCAN: can-io never became active"
    tail -20 /tmp/can-run.log
fi
vmtest can_canio_state "$(col can-io state)"
vmtest can_wecc_cycles "$(col wecc cycles)"
vmtest can_canio_cycles "$(col can-io cycles)"
vmtest can_vcan0_rx $(($(stat vcan0 rx_packets) - rx0))
vmtest can_vcan1_rx $(($(stat vcan1 rx_packets) - rx1))
# What the wire carries, by direction, seen by a third socket.
for i in vcan0 vcan1; do
    inject sniff "$i" --ms 1000
    vmtest "sniff_${i}_telemetry" "$(injected sniff_telemetry)"
    vmtest "sniff_${i}_commands" "$(injected sniff_commands)"
done

# 4. A pulled interface: safe state, reason bus_error; back when it returns.
ip link set vcan1 down
wait_state can-io safe 30 bus_error || bad "vcan1 down: can-io did not enter the safe state with bus_error"
vmtest down_canio_state "$(col can-io state)"
vmtest down_canio_faults "$(col can-io faults)"
ip link set vcan1 up
if wait_state can-io active 30; then
    vmtest up_recovery by_itself
else
    note "can-io still $(col can-io state) ($(col can-io faults)) after vcan1 came back; trying tandem resume"
    tandem resume
    if wait_state can-io active 30; then vmtest up_recovery after_resume; else vmtest up_recovery none; fi
fi
vmtest up_canio_state "$(col can-io state)"

# 5. Malformed frames from a raw socket, on the telemetry IDs can-io reads
# on each bus (the config's [[can.bus]] ids), then a flood.
snap
rej0=$(col can-io rejected)
inject malformed vcan0 --ids 50,52,54,56,58,59 --flood 10000 || bad "injection on vcan0 failed"
t0=$(injected total)
inject malformed vcan1 --ids 51,53,55,57 --flood 1000 || bad "injection on vcan1 failed"
t1=$(injected total)
vmtest inject_total $((${t0:-0} + ${t1:-0}))
sleep 2
if pidof tandem-can-io > /dev/null; then vmtest inject_canio_alive yes; else vmtest inject_canio_alive no; fi
# Counted and ignored: nothing here may latch the safe state.
wait_state can-io active 30 || bad "after the malformed frames can-io is not active"
vmtest inject_canio_state "$(col can-io state)"
rej1=$(col can-io rejected)
vmtest inject_rejected_before "${rej0:-none}"
vmtest inject_rejected_after "${rej1:-none}"
vmtest inject_rejected_rise $((${rej1:-0} - ${rej0:-0}))

# 6. Well-formed frames carrying joint angles no joint can have (±3276.8°):
# can-io drops them as implausible and counts them; they must not pass for
# a ROM excursion (no latch), and can-io stays active on the real stream.
rej2=$(col can-io rejected)
inject angles vcan0 --ids 50 --repeat 100 || bad "angle injection on vcan0 failed"
inject angles vcan1 --ids 51 --repeat 100 || bad "angle injection on vcan1 failed"
sleep 2
if wait_state can-io safe 3 rom_exceeded; then
    vmtest angles_outcome rom_exceeded
    tandem resume
elif pidof tandem-can-io > /dev/null; then
    vmtest angles_outcome ignored
else
    vmtest angles_outcome died
fi
rej3=$(col can-io rejected)
vmtest angles_rejected_rise $((${rej3:-0} - ${rej2:-0}))
wait_state can-io active 30 || bad "after the impossible angles can-io is not active"
vmtest angles_canio_state "$(col can-io state)"

# One operator e-stop over SocketCAN for can-io's e-stop latency (reported).
tandem estop 2>&1 | sed 's/^/  | /' || note "tandem estop did not answer"
stop_run "$run" stop_exit
tail -15 /tmp/can-run.log | sed 's/^/  | /'
# can-io's exit summaries of the SocketCAN run: `p50 X µs, p99 Y µs, …, max Z µs`.
lat() {
    sed -n "s/.*can-io: $1: n \([0-9]*\) p50 \([0-9.]*\) µs, p99 \([0-9.]*\) µs.* max \([0-9.]*\) µs.*/n=\1,p50=\2us,p99=\3us,max=\4us/p" /tmp/can-run.log | tail -1
}
vmtest can_chain_latency "$(lat 'chain latency')"
vmtest can_estop_latency "$(lat 'e-stop published → stop frame on the bus')"
# The realtime setup can-io reported, and what tandem doctor says of the kernel.
if grep -q "can-io: realtime setup complete" /tmp/can-run.log; then
    vmtest canio_fifo complete
else
    vmtest canio_fifo "$(grep -m1 'can-io: running without' /tmp/can-run.log | tr ' ' '_' | cut -c1-120)"
fi
tandem doctor --config "$CFG" > /tmp/doctor.txt 2>&1
sed 's/^/  | /' /tmp/doctor.txt
vmtest doctor_kernel "$(awk '/PREEMPT_RT/ {print $1; exit}' /tmp/doctor.txt)"
exit $fail
