#!/bin/sh
# Boots the installed units under a real PID 1: a minimal Debian (debootstrap), booted with
# systemd-nspawn (this checkout bound read-only at /leash), entered with nsenter, and Leash
# installed in it by `deploy/install.sh --no-build` as on a host (the user, tmpfiles, the
# configuration's group, the check of the configuration, daemon-reload). Then:
#   1. filter-daemon@uav1 starts and notifies readiness (Type=notify: `systemctl start` returns
#      once READY=1 came), and is still running after 3 watchdog periods (it feeds WatchdogSec);
#   2. after `kill -9` of its main process it is running again, with a new PID, within 5 s;
#   3. plant-sim.service flies its realtime scenario against filter-daemon@sim and its
#      ground-truth summary shows 0 ticks outside L_max and 0 below ground;
#   4. `systemctl stop` leaves both daemons inactive, not failed;
#   5. the journal holds no seccomp kill (SIGSYS, status=31) and no failed unit of ours.
# Any of these failing fails the script (exit 1), with the journal printed.
#
#   deploy/boot-units.sh [--workdir DIR]      (root; needs a release build)
#   deploy/boot-units.sh --tree-only [--workdir DIR]
#                                             (only the Debian tree; CI builds it in the
#                                             background while it compiles)
#
# Needs debootstrap, systemd-nspawn (systemd-container) and nsenter; as root on Debian it
# installs the first two itself. The Debian tree is kept in DIR/rootfs (default
# target/unit-boot) and reused; LEASH_DEBIAN_MIRROR overrides the mirror.
set -eu
repo=$(cd "$(dirname "$0")/.." && pwd)
work=$repo/target/unit-boot
tree_only=0
while [ $# -gt 0 ]; do
    case "$1" in
        --workdir) work=$2; shift 2 ;;
        --tree-only) tree_only=1; shift ;;
        -h|--help) sed -n '2,22p' "$0"; exit 0 ;;
        *) echo "boot-units.sh: unknown argument $1 (see --help)" >&2; exit 64 ;;
    esac
done
rootfs=$work/rootfs
mirror=${LEASH_DEBIAN_MIRROR:-http://deb.debian.org/debian}

say() { echo "boot-units: $*"; }
leader=
seccomp='SIGSYS|status=31/SYS|code=dumped, status=31|seccomp'
fail() {
    echo "boot-units: FAILED: $*" >&2
    if [ -n "$leader" ]; then
        echo "--- seccomp kills in the container's journal:" >&2
        journal | grep -E "$seccomp" >&2 || echo "(none)" >&2
        echo "--- the journal's last 40 lines:" >&2
        journal | tail -40 >&2
    fi
    exit 1
}

if ! command -v debootstrap >/dev/null 2>&1 || ! command -v systemd-nspawn >/dev/null 2>&1; then
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
        debootstrap systemd-container >/dev/null
fi
command -v nsenter >/dev/null 2>&1 || fail "nsenter (util-linux) missing"

# --- the tree -------------------------------------------------------------------------------
if [ ! -x "$rootfs/lib/systemd/systemd" ]; then
    say "debootstrap bookworm (minbase, systemd) into $rootfs"
    rm -rf "$rootfs.partial"
    mkdir -p "$work"
    debootstrap --variant=minbase --include=systemd,systemd-sysv bookworm "$rootfs.partial" "$mirror" \
        > "$work/debootstrap.log" 2>&1 || { tail -20 "$work/debootstrap.log"; fail "debootstrap"; }
    mv "$rootfs.partial" "$rootfs"
fi
if [ "$tree_only" = 1 ]; then
    say "the Debian tree is ready in $rootfs"
    exit 0
fi
rm -f "$rootfs/var/log/leash/sil/summary.json"

# --- the boot -------------------------------------------------------------------------------
machine=leash-boot-$$
log=$work/console.log
# --keep-unit and --register=no: this host may have no system bus to register on.
target=${CARGO_TARGET_DIR:-$repo/target}
[ -x "$target/release/filter-daemon" ] && [ -x "$target/release/plant-sim" ] \
    || fail "no release build in $target/release (cargo build --release -p filter-daemon -p plant-sim)"
systemd-nspawn -D "$rootfs" -b --keep-unit --register=no -M "$machine" --console=read-only \
    --bind-ro="$repo:/leash" --bind-ro="$target:/leash/target" \
    > "$log" 2>&1 &
nspawn=$!
cleanup() {
    if [ -n "$leader" ]; then
        nsenter -t "$leader" -a systemctl poweroff >/dev/null 2>&1 || true
    fi
    i=0
    while kill -0 "$nspawn" 2>/dev/null && [ $i -lt 100 ]; do sleep 0.1; i=$((i + 1)); done
    kill -9 "$nspawn" 2>/dev/null || true
}
trap cleanup EXIT

# The container's PID 1 is nspawn's child (nspawn reaps it as a subreaper).
i=0
while [ -z "$leader" ]; do
    leader=$(pgrep -P "$nspawn" | head -1 || true)
    i=$((i + 1))
    [ $i -lt 200 ] || { cat "$log"; fail "no container init after 20 s"; }
    [ -n "$leader" ] || sleep 0.1
done
inside() { nsenter -t "$leader" -a "$@"; }
journal() { inside journalctl -b --no-pager -o short-monotonic "$@"; }
# Until its manager answers (its socket comes a moment after PID 1; before that systemctl says
# "offline" or cannot connect: a CI run on a busy host failed on the first), then until it
# settles.
i=0
while :; do
    state=$(inside systemctl is-system-running --wait 2>&1 || true)
    case "$state" in
        *"Failed to connect"*|offline|"") ;;
        *) break ;;
    esac
    i=$((i + 1))
    [ $i -lt 300 ] || break
    sleep 0.1
done
case "$state" in
    running|degraded) say "booted ($state), PID 1 is host PID $leader" ;;
    *) cat "$log"; fail "the container did not boot: $state" ;;
esac
inside env CARGO_TARGET_DIR=/leash/target /leash/deploy/install.sh --no-build > "$work/install.log" 2>&1 \
    || { cat "$work/install.log"; fail "deploy/install.sh in the container"; }
say "installed by deploy/install.sh: $(tail -1 "$work/install.log")"
prop() { inside systemctl show -p "$2" --value "$1"; }

# --- 1. start, readiness, watchdog ----------------------------------------------------------
unit=filter-daemon@uav1.service
inside systemctl start "$unit" || { fail "$unit did not start"; }
[ "$(prop $unit ActiveState)/$(prop $unit SubState)" = active/running ] || { fail "$unit not running after start"; }
[ "$(prop $unit Type)" = notify ] || fail "$unit is not Type=notify"
watchdog_us=$(prop $unit WatchdogUSec)
say "$unit started and notified readiness (watchdog $watchdog_us)"
pid=$(prop $unit MainPID)
sleep 6
[ "$(prop $unit ActiveState)" = active ] || { fail "$unit died within 3 watchdog periods"; }
[ "$(prop $unit MainPID)" = "$pid" ] && [ "$(prop $unit NRestarts)" = 0 ] \
    || { fail "$unit restarted within 3 watchdog periods (watchdog not fed?)"; }
say "$unit fed its watchdog for 6 s (PID $pid, 0 restarts)"

# --- 2. kill -9 and back --------------------------------------------------------------------
inside sh -c "kill -9 $pid"
t0=$(date +%s%N)
back=
while [ -z "$back" ]; do
    now=$(date +%s%N)
    [ $(( (now - t0) / 1000000 )) -lt 5000 ] || { fail "$unit not back within 5 s of kill -9"; }
    new=$(prop $unit MainPID)
    if [ "$(prop $unit ActiveState)/$(prop $unit SubState)" = active/running ] && [ "$new" != 0 ] && [ "$new" != "$pid" ]; then
        back=$(( (now - t0) / 1000000 ))
    else
        sleep 0.02
    fi
done
[ "$(prop $unit NRestarts)" = 1 ] || fail "$unit: NRestarts $(prop $unit NRestarts) after one kill"
say "$unit back $back ms after kill -9 (PID $pid -> $new, ready again)"

# --- 3. a realtime flight -------------------------------------------------------------------
sim=plant-sim.service
inside systemctl start "$sim" || { fail "$sim did not start"; }
i=0
while [ "$(prop $sim ActiveState)" = active ] || [ "$(prop $sim ActiveState)" = activating ]; do
    i=$((i + 1))
    [ $i -lt 1200 ] || { fail "$sim still flying after 120 s"; }
    sleep 0.1
done
[ "$(prop $sim Result)" = success ] || { fail "$sim: $(prop $sim Result)"; }
summary=$rootfs/var/log/leash/sil/summary.json
[ -f "$summary" ] || fail "$sim wrote no $summary"
python3 - "$summary" <<'EOF' || fail "the flight's summary"
import json, sys
s = json.load(open(sys.argv[1]))["scenarios"][0]
print(f"boot-units: {s['name']} flown in {s['mode']} mode: max |p| {s['max_radius_m']:.3f} m against "
      f"L_max {s['l_max_m']} m, {s['violation_ticks']} ticks outside, {s['ground_violation_ticks']} "
      f"below ground, {s['fallback_ticks']} fallbacks of {s['ticks']} ticks")
ok = (s["ticks"] > 0 and s["violation_ticks"] == 0 and s["ground_violation_ticks"] == 0
      and s["max_radius_m"] < s["l_max_m"] and s["nonfinite_commands"] == 0)
sys.exit(0 if ok else 1)
EOF

# --- 4. stop --------------------------------------------------------------------------------
for u in "$unit" filter-daemon@sim.service; do
    inside systemctl stop "$u"
    st=$(prop "$u" ActiveState)
    [ "$st" = inactive ] || { fail "$u is $st after stop"; }
done
say "both daemons stopped cleanly (inactive)"

# --- 5. the journal -------------------------------------------------------------------------
# The journal is read: it holds the daemon's own start.
journal -u "$unit" | grep -q "Started $unit" || fail "the journal does not show $unit starting"
if journal | grep -qE "$seccomp"; then
    fail "a seccomp kill in the journal"
fi
failed=$(inside systemctl list-units --failed --no-legend --plain 'filter-daemon@*' 'plant-sim*' || true)
[ -z "$failed" ] || fail "failed units: $failed"
say "journal: no seccomp kill, no failed unit of ours"
say "passed"
