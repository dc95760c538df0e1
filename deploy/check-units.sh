#!/bin/sh
# CI's check of the systemd units: stage an install (deploy/install.sh --destdir), then
#   - `systemd-analyze verify` of every unit must print nothing (an unknown key is only a
#     warning to systemd, an error here), and
#   - `systemd-analyze security --offline=yes` must rate every unit at most 3.0 (template
#     instance filter-daemon@uav1).
# Needs systemd-analyze (Debian: apt-get install systemd) and a release build.
set -eu
repo=$(cd "$(dirname "$0")/.." && pwd)
stage=$repo/target/unit-stage
rm -rf "$stage"
"$repo/deploy/install.sh" --destdir "$stage" --no-build >/dev/null
# The host's own units (sysinit.target, ...) so that dependencies resolve inside the stage.
mkdir -p "$stage/usr/lib/systemd"
cp -r /usr/lib/systemd/system "$stage/usr/lib/systemd/"
# Installed binaries find their data beside their install location, not in the build tree.
listed=$(cd / && env -u CARGO_MANIFEST_DIR -u LEASH_DATA_DIR "$stage/usr/local/bin/plant-sim" scenarios)
case "$listed" in
    "scenarios in $stage/usr/local/share/leash/scenarios:"*) echo "installed plant-sim finds its scenarios in share/leash" ;;
    *) echo "installed plant-sim looked elsewhere:"; echo "$listed"; exit 1 ;;
esac
"$stage/usr/local/bin/filter-daemon" check-config "$stage/etc/leash/filter-daemon.toml" >/dev/null
units="filter-daemon@uav1.service plant-sim.service"
out=$(systemd-analyze verify --root="$stage" $units 2>&1) || { echo "$out"; exit 1; }
if [ -n "$out" ]; then
    echo "systemd-analyze verify is not clean:"
    echo "$out"
    exit 1
fi
echo "systemd-analyze verify: clean ($units)"
for unit in $units; do
    report=$(systemd-analyze security --offline=yes --root="$stage" --threshold=30 "$unit" 2>&1) || {
        echo "$report"
        echo "$unit: exposure above 3.0"
        exit 1
    }
    echo "$report" | tail -1
done
