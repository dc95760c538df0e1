#!/bin/sh
# Installs Leash on this host (as root), or into a staging tree with --destdir.
#
#   deploy/install.sh [--prefix /usr/local] [--destdir DIR] [--no-build]
#
# Puts every file where the units and the binaries look for it:
#   PREFIX/bin/{filter-daemon,plant-sim}
#   PREFIX/share/leash/{scenarios,sweeps}/     plant-sim's data, found beside the binary
#   PREFIX/share/leash/scenarios/tether/       the tether's-limits scenarios
#   PREFIX/share/doc/leash/                    README.md, deploy/README.md
#   /etc/leash/filter-daemon.toml              kept if it exists (the new one goes beside it)
#   /etc/systemd/system/{filter-daemon@.service,plant-sim.service}
#   /usr/lib/sysusers.d/leash.conf, /usr/lib/tmpfiles.d/leash.conf
#   /etc/udev/rules.d/99-leash-cpu-dma-latency.rules
# Without --destdir it then creates the user and /tmp/iceoryx2, checks the configuration and
# reloads systemd; it enables nothing (systemctl enable --now filter-daemon@uav1 does).
set -eu

prefix=/usr/local
destdir=
build=yes
while [ $# -gt 0 ]; do
    case "$1" in
        --prefix) prefix=$2; shift 2 ;;
        --destdir) destdir=$2; shift 2 ;;
        --no-build) build=no; shift ;;
        -h|--help) sed -n '2,16p' "$0"; exit 0 ;;
        *) echo "install.sh: unknown argument $1 (see --help)" >&2; exit 64 ;;
    esac
done

repo=$(cd "$(dirname "$0")/.." && pwd)
cd "$repo"
if [ "$build" = yes ]; then
    cargo build --release -p filter-daemon -p plant-sim
fi
target=${CARGO_TARGET_DIR:-$repo/target}/release

root=$destdir
install -d "$root$prefix/bin" "$root$prefix/share/leash" "$root$prefix/share/doc/leash/deploy" \
    "$root/etc/leash" "$root/etc/systemd/system" "$root/usr/lib/sysusers.d" \
    "$root/usr/lib/tmpfiles.d" "$root/etc/udev/rules.d"
install -m 0755 "$target/filter-daemon" "$target/plant-sim" "$root$prefix/bin/"
for data in scenarios sweeps; do
    rm -rf "$root$prefix/share/leash/$data"
    install -d "$root$prefix/share/leash/$data"
    install -m 0644 plant-sim/$data/*.toml "$root$prefix/share/leash/$data/"
done
install -d "$root$prefix/share/leash/scenarios/tether"
install -m 0644 plant-sim/scenarios/tether/*.toml "$root$prefix/share/leash/scenarios/tether/"
install -m 0644 README.md "$root$prefix/share/doc/leash/"
install -m 0644 deploy/README.md "$root$prefix/share/doc/leash/deploy/"

# The configuration is the operator's: never overwritten.
if [ -e "$root/etc/leash/filter-daemon.toml" ]; then
    install -m 0640 deploy/config/filter-daemon.toml "$root/etc/leash/filter-daemon.toml.new"
    echo "install.sh: kept /etc/leash/filter-daemon.toml; the shipped one is filter-daemon.toml.new"
else
    install -m 0640 deploy/config/filter-daemon.toml "$root/etc/leash/"
fi

# Units name /usr/local; another prefix is written into them.
for unit in filter-daemon@.service plant-sim.service; do
    sed "s#/usr/local/#$prefix/#g" "deploy/systemd/$unit" > "$root/etc/systemd/system/$unit"
    chmod 0644 "$root/etc/systemd/system/$unit"
done
install -m 0644 deploy/sysusers.d/leash.conf "$root/usr/lib/sysusers.d/leash.conf"
install -m 0644 deploy/tmpfiles.d/leash.conf "$root/usr/lib/tmpfiles.d/leash.conf"
install -m 0644 deploy/udev/99-leash-cpu-dma-latency.rules "$root/etc/udev/rules.d/"

if [ -n "$destdir" ]; then
    echo "install.sh: staged into $destdir"
    exit 0
fi
systemd-sysusers /usr/lib/sysusers.d/leash.conf
systemd-tmpfiles --create /usr/lib/tmpfiles.d/leash.conf
chgrp leash /etc/leash /etc/leash/filter-daemon.toml
chmod 0750 /etc/leash
udevadm control --reload-rules 2>/dev/null && udevadm trigger --subsystem-match=misc 2>/dev/null || true
"$prefix/bin/filter-daemon" check-config /etc/leash/filter-daemon.toml
systemctl daemon-reload
echo "install.sh: installed; start a vehicle with: systemctl enable --now filter-daemon@uav1"
