#!/usr/bin/env bash
# Several hosts on one machine: one Linux network namespace per host of
# deploy/fleet.conf, each with one veth into a bridge that lives in a namespace
# of its own, so that no address exists outside the namespaces.
#
#   deploy/netns.sh up                 make the hosts (again, from scratch)
#   deploy/netns.sh run [FLAGS...]     run the fleet there; the monitor's metrics
#                                      JSON goes to stdout, each host's log to $LOGS
#   deploy/netns.sh down               remove everything `up` made
#
# FLAGS go to every agent (e.g. --seed 3 --controller switching). Environment:
# FORMATION (the binary; default target/release/formation, else target/debug),
# FLEET_CONF (default deploy/fleet.conf), NETNS_PREFIX (default fm), LOGS.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
conf="${FLEET_CONF:-$here/fleet.conf}"
prefix="${NETNS_PREFIX:-fm}"
switch="$prefix-switch"

die() { echo "netns.sh: $*" >&2; exit 1; }

[[ $# -ge 1 ]] || die "usage: netns.sh up|down|run [FLAGS...]"
[[ $(id -u) -eq 0 ]] || die "must run as root (it creates network namespaces): sudo bash $0 $1"
command -v ip >/dev/null || die "needs iproute2 (ip): apt-get install iproute2"
[[ -r $conf ]] || die "cannot read the fleet description $conf"

# host address command..., one per line of the description.
hosts() { grep -Ev '^[[:space:]]*(#|$)' "$conf"; }

down() {
    for ns in $(ip netns list | awk '{print $1}' | grep -E "^$prefix-" || true); do
        # Anything still running in a host goes with it.
        for pid in $(ip netns pids "$ns" 2>/dev/null); do kill "$pid" 2>/dev/null || true; done
        ip netns delete "$ns"
    done
}

up() {
    down
    ip netns add "$switch"
    ip -n "$switch" link add br0 type bridge
    ip -n "$switch" link set br0 up
    while read -r host address _; do
        local ns="$prefix-$host"
        ip netns add "$ns"
        ip -n "$ns" link set lo up
        ip link add "v-$host" netns "$switch" type veth peer name eth0 netns "$ns"
        ip -n "$switch" link set "v-$host" master br0 up
        ip -n "$ns" addr add "$address/24" dev eth0
        ip -n "$ns" link set eth0 up
    done < <(hosts)
    echo "netns.sh: hosts up: $(hosts | awk '{printf "%s=%s ", $1, $2}')" >&2
}

run() {
    local exe="${FORMATION:-}"
    if [[ -z $exe ]]; then
        for candidate in "$here/../target/release/formation" "$here/../target/debug/formation"; do
            [[ -x $candidate ]] && exe="$(cd "$(dirname "$candidate")" && pwd)/formation" && break
        done
    fi
    [[ -n $exe && -x $exe ]] || die "no formation binary: build it (cargo build --release) or set FORMATION"
    ip netns list | grep -q "^$switch" || die "the hosts are not up: bash $0 up"
    local router
    router="tcp/$(hosts | awk '$1 == "router" {print $2}'):7447"
    local logs="${LOGS:-$(mktemp -d)}"
    mkdir -p "$logs"
    local ARGS="--mode client --connect $router $*"
    local pids=() monitor="" sim=""
    trap 'kill "${pids[@]}" 2>/dev/null || true' EXIT
    while read -r host _ cmd; do
        local line="${cmd//\$ARGS/$ARGS}"
        line="${line//\$ROUTER/$router}"
        # shellcheck disable=SC2086 # the description's words are the arguments
        if [[ $host == monitor ]]; then
            ip netns exec "$prefix-$host" "$exe" $line >"$logs/monitor.json" 2>"$logs/$host.log" &
        else
            ip netns exec "$prefix-$host" "$exe" $line >"$logs/$host.out" 2>"$logs/$host.log" &
        fi
        pids+=($!)
        case $host in
        router)
            # Wait until it listens before anyone connects.
            for _ in $(seq 100); do
                grep -q listening "$logs/router.out" 2>/dev/null && break
                sleep 0.1
            done
            grep -q listening "$logs/router.out" || die "the router did not start: $(cat "$logs/router.log")"
            ;;
        monitor) monitor=$! ;;
        sim) sim=$! ;;
        esac
    done < <(hosts)
    [[ -n $sim && -n $monitor ]] || die "$conf has no sim or no monitor"
    wait "$sim" || die "the sim failed; logs in $logs: $(tail -n 3 "$logs/sim.log")"
    wait "$monitor" || die "the monitor failed; logs in $logs: $(tail -n 3 "$logs/monitor.log")"
    cat "$logs/monitor.json"
    echo "netns.sh: logs in $logs" >&2
}

case "$1" in
up) up ;;
down) down ;;
run) shift; run "$@" ;;
*) die "unknown command $1: use up, down or run" ;;
esac
