#!/usr/bin/env bash
# Determinism fixtures: runs a set of sim, replay and ROS 2 bag replay jobs with a given
# botlab binary and prints one SHA-256 line per output that must not change across a
# refactoring (trajectory.csv, map.map, and the /pose stream of run.mcap: log time and bytes
# of every message). Compare two binaries:
#   scripts/determinism-fixtures.sh OLD_BINARY /tmp/a > a.txt
#   scripts/determinism-fixtures.sh NEW_BINARY /tmp/b > b.txt && diff a.txt b.txt
# Needs python3 with the `mcap` package (pip install mcap) for the /pose streams. BAG=FOLDER
# adds a ROS 2 bag replay; the bag test writes one with
#   BOTLAB_KEEP_BAG=/tmp/bag cargo test --test system ros2_bag::slam_on
set -euo pipefail
bin=$(realpath "$1")
out=$2
cd "$(dirname "$0")/.."
rm -rf "$out"
mkdir -p "$out"
run() { # name, args...
    local name=$1
    shift
    "$bin" "$@" --out "$out/$name" >"$out/$name.stdout" 2>"$out/$name.stderr" || echo "$name exit $?" >>"$out/exits.txt"
}
run square sim --seed 1
run slam_tour sim --world maps/drive_square_10mx10m_5cm.map --estimator slam --mission path \
    --waypoints maps/tour_drive_square.txt --seed 2
run mcl_global sim --world maps/obstacle_slam_10mx10m_5cm.map --estimator mcl \
    --map maps/obstacle_slam_10mx10m_5cm.map --init global --kidnap 20,0.5,0.5,1.0 \
    --max-sim-time 40 --seed 3
run explore sim --world maps/convex_10mx10m_5cm.map --estimator slam --mission explore \
    --max-sim-time 300 --seed 1
run explore_rooms sim --estimator slam --mission explore --max-sim-time 600 --seed 2
run goto sim --world maps/obstacle_slam_10mx10m_5cm.map --estimator slam --mission goto \
    --goal 2.0,2.0 --max-sim-time 120 --seed 1
run replay_slam replay "$out/slam_tour/run.mcap"
run replay_odometry replay "$out/slam_tour/run.mcap" --estimator odometry
if [ -n "${BAG:-}" ]; then
    run bag replay "$BAG"
fi
cat "$out/exits.txt" 2>/dev/null || true
for f in $(cd "$out" && ls -d */ | tr -d /); do
    for file in trajectory.csv map.map; do
        [ -f "$out/$f/$file" ] && echo "$(sha256sum <"$out/$f/$file" | cut -c1-16) $f/$file"
    done
    if [ -f "$out/$f/run.mcap" ]; then
        python3 - "$out/$f/run.mcap" "$f" <<'PY'
import hashlib, sys
from mcap.reader import make_reader
h = hashlib.sha256()
n = 0
with open(sys.argv[1], "rb") as f:
    for schema, channel, message in make_reader(f).iter_messages(topics=["/pose"]):
        h.update(message.log_time.to_bytes(8, "little"))
        h.update(message.data)
        n += 1
print(f"{h.hexdigest()[:16]} {sys.argv[2]}/pose ({n} messages)")
PY
    fi
done
