#!/usr/bin/env bash
# Two hosts on one machine, as near to two machines as one kernel gets:
# two network namespaces joined by a veth pair (10.77.0.1 and 10.77.0.2),
# each with its own /dev/shm and /tmp, so nothing is shared but the wire
# (and this source tree, where the recording and the logs go). The line
# PC runs the source, Lowering and the recorder; the box runs Closing and
# Lifting (the split of launch/zenoh-two-hosts.toml, over these addresses).
#
#   sudo launch/netns-check.sh [OBJECTS] [EVENTS...]
#
# EVENTS happen in order once the run is under way, each after the last
# has taken effect, then the run goes to its end:
#   peers       `graspline peers`, asked on the line PC
#   scale       `graspline scale closing 2`, asked on the line PC
#   swap        `graspline swap lifting learned`, asked on the line PC
#   cut=S       the wire goes down for S seconds
#   restart     the box's supervisor is killed (SIGKILL, with its
#               processes) and started again at once (its members
#               come back under the same ids)
#   desk        `graspline plan` of one part from a third host, a desk
#               wired to the line PC alone (10.78.0.2; it reaches the
#               line PC's 10.77.0.1 through it, never the box), then
#               `graspline peers` from there (it names what it cannot reach)
# Then it prints the line PC's last words and the recording's report, and
# removes the namespaces. LISTEN_ON=0.0.0.0 has each supervisor listen on
# every interface (as launch/zenoh-two-hosts.toml suggests) instead of its
# wire's address. Needs root (ip netns, mount) and the release
# binary (GRASPLINE=path, default the cargo target's).
set -euo pipefail
cd "$(dirname "$0")/.."
objects=${1:-100}
shift || true
target=${CARGO_TARGET_DIR:-target}
exe=$(realpath "${GRASPLINE:-$target/release/graspline}")
export GRASPLINE_MODELS=${GRASPLINE_MODELS:-$PWD/models}
out=$PWD/runs/netns
rm -rf "$out"
mkdir -p "$out"
launch=$out/two-hosts.toml
cat >"$launch" <<EOF
[bus]
transport = "zenoh"
root = "netns"
zenoh_connect = ["tcp/10.77.0.1:7447", "tcp/10.77.0.2:7447"]
[source]
objects = $objects
seed = 1
host = "line-pc"
[stages.lowering]
host = "line-pc"
[stages.closing]
host = "net-box"
[stages.lifting]
host = "net-box"
[recorder]
out = "$out/run.mcap"
host = "line-pc"
EOF

cleanup() {
    for ns in gl-line gl-box gl-desk; do
        ip netns pids "$ns" 2>/dev/null | xargs -r kill -9 2>/dev/null || true
        ip netns del "$ns" 2>/dev/null || true
    done
}
trap cleanup EXIT
cleanup
ip netns add gl-line
ip netns add gl-box
ip netns add gl-desk
ip link add gl-veth-line type veth peer name gl-veth-box
ip link set gl-veth-line netns gl-line
ip link set gl-veth-box netns gl-box
for side in line:1 box:2; do
    ns=gl-${side%%:*}
    ip -n "$ns" addr add "10.77.0.${side##*:}/24" dev "gl-veth-${side%%:*}"
    ip -n "$ns" link set lo up
    ip -n "$ns" link set "gl-veth-${side%%:*}" up
done
ip link add gl-veth-desk type veth peer name gl-veth-ld
ip link set gl-veth-desk netns gl-desk
ip link set gl-veth-ld netns gl-line
ip -n gl-line addr add 10.78.0.1/24 dev gl-veth-ld
ip -n gl-line link set gl-veth-ld up
ip -n gl-desk addr add 10.78.0.2/24 dev gl-veth-desk
ip -n gl-desk link set lo up
ip -n gl-desk link set gl-veth-desk up
# The line PC does not forward: the desk reaches its 10.77.0.1, not the box.
ip -n gl-desk route add 10.77.0.0/24 via 10.78.0.1

# `ip netns exec` runs in a mount namespace of its own: the tmpfs mounts
# stay inside it.
on() {
    local ns=$1
    shift
    ip netns exec "$ns" sh -c 'mount -t tmpfs shm /dev/shm && mount -t tmpfs tmp /tmp && exec "$@"' sh "$@"
}
up_box() {
    on gl-box "$exe" up "$launch" --host net-box --zenoh-listen "tcp/${LISTEN_ON:-10.77.0.2}:7447" \
        --logs "$out/logs-box" 2>>"$out/box.err" &
    box=$!
}
t0=$(date +%s.%N)
up_box
on gl-line "$exe" up "$launch" --host line-pc --zenoh-listen "tcp/${LISTEN_ON:-10.77.0.1}:7447" \
    --logs "$out/logs-line" --until-done 2>"$out/line.err" &
line=$!
say() { printf '%6.1f s  %s\n' "$(awk -v a="$t0" -v b="$(date +%s.%N)" 'BEGIN { print b - a }')" "$*"; }
say "started: line PC pid $line, box pid $box"
sleep 15
for event in "$@"; do
    case $event in
    scale)
        say "scale closing 2: $(on gl-line "$exe" scale closing 2 --timeout 20 --root netns --transport zenoh \
            --zenoh-connect tcp/10.77.0.1:7447 2>&1)"
        ;;
    swap)
        say "swap lifting learned: $(on gl-line "$exe" swap lifting learned --timeout 20 --root netns \
            --transport zenoh --zenoh-connect tcp/10.77.0.1:7447 2>&1)"
        ;;
    peers)
        say "peers seen from the line PC:"
        on gl-line "$exe" peers --root netns --transport zenoh --zenoh-connect tcp/10.77.0.1:7447 2>&1
        ;;
    desk)
        python3 -c "
from PIL import Image, ImageDraw
im = Image.new('L', (60, 130), 0)
ImageDraw.Draw(im).rectangle([15, 10, 44, 119], fill=255)
im.save('$out/bar.png')"
        desk_rc=0
        desk_t0=$(date +%s.%N)
        on gl-desk "$exe" plan "$out/bar.png" --mm-per-px 0.5 --root netns --transport zenoh \
            --zenoh-connect tcp/10.77.0.1:7447 --json "$out/desk-plan.json" >"$out/desk.out" 2>"$out/desk.err" ||
            desk_rc=$?
        say "plan from the desk: exit $desk_rc in $(awk -v a="$desk_t0" -v b="$(date +%s.%N)" 'BEGIN { printf "%.1f", b - a }') s: \
$(grep accepted "$out/desk.out" | tail -n 1)$(grep -v WARN "$out/desk.err" | tail -n 1); \
$(grep -c WARN "$out/desk.err") zenoh warnings"
        # The box's nodes are out of the desk's reach: `peers` names them.
        desk_rc=0
        on gl-desk "$exe" peers --root netns --transport zenoh --zenoh-connect tcp/10.77.0.1:7447 \
            >"$out/desk-peers.out" 2>"$out/desk-peers.err" || desk_rc=$?
        say "peers from the desk: exit $desk_rc, $(($(wc -l <"$out/desk-peers.out") - 1)) nodes listed; \
$(grep -v WARN "$out/desk-peers.err" | tail -n 1 | cut -c1-160)"
        ;;
    cut=*)
        say "wire down for ${event#cut=} s"
        ip -n gl-line link set gl-veth-line down
        sleep "${event#cut=}"
        ip -n gl-line link set gl-veth-line up
        say "wire up"
        sleep 5
        ;;
    restart)
        say "box killed"
        ip netns pids gl-box | xargs -r kill -9
        wait "$box" 2>/dev/null || true
        up_box
        say "box started again: pid $box"
        sleep 10
        ;;
    *)
        echo "unknown event $event" >&2
        exit 2
        ;;
    esac
done
wait "$line" && rc=0 || rc=$?
say "line PC exited $rc: $(tail -n 1 "$out/line.err")"
kill -TERM "$box" 2>/dev/null || true
wait "$box" 2>/dev/null || true
say "box stopped: $(tail -n 1 "$out/box.err")"
"$exe" report "$out/run.mcap" | head -n 30
exit "$rc"
