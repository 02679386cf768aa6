#!/usr/bin/env bash
# Two emulated hosts on this machine for runs split over hosts (feature net):
# network namespaces agv-a and agv-b joined by a veth pair (10.77.0.1 and
# 10.77.0.2, addresses that exist only inside them), and, on request, a
# Wi-Fi-like link (tc netem: delay, jitter, loss). Needs root and iproute2.
#
#   scripts/netns-hosts.sh up                  # make the hosts
#   scripts/netns-hosts.sh exec a|b CMD...     # run CMD on host a or b, with a
#                                              # private /dev/shm (its own tmpfs)
#   scripts/netns-hosts.sh netem 5ms 2ms 1%    # delay, jitter, loss on the link
#   scripts/netns-hosts.sh clear               # the link without netem
#   scripts/netns-hosts.sh cut | restore       # take host b's link down / up
#   scripts/netns-hosts.sh down                # remove everything
#
# On host b: orchestrator host --listen tcp/10.77.0.2:7448 --name b
# On host a: orchestrator run CONFIG, with [[hosts]] name = "b",
#            endpoint = "tcp/10.77.0.2:7448" (multicast scouting is off: only
#            the given endpoints are ever contacted).
set -euo pipefail
A=agv-a B=agv-b VA=agv-va VB=agv-vb
ns() { [ "$1" = a ] && echo $A || echo $B; }
case "${1:-}" in
  up)
    ip netns add $A
    ip netns add $B
    ip link add $VA netns $A type veth peer name $VB netns $B
    ip -n $A addr add 10.77.0.1/24 dev $VA
    ip -n $B addr add 10.77.0.2/24 dev $VB
    for n in $A $B; do ip -n $n link set lo up; done
    ip -n $A link set $VA up
    ip -n $B link set $VB up
    ;;
  exec)
    host=$(ns "$2"); shift 2
    # A private mount namespace with its own /dev/shm: the host's iceoryx2
    # domain is nobody else's, and goes with the host.
    exec ip netns exec "$host" unshare --mount --propagation private \
      sh -c 'mount -t tmpfs -o mode=1777 tmpfs /dev/shm && exec "$@"' sh "$@"
    ;;
  netem)
    ip netns exec $A tc qdisc replace dev $VA root netem delay "$2" "$3" loss "$4"
    ip netns exec $B tc qdisc replace dev $VB root netem delay "$2" "$3" loss "$4"
    ;;
  clear)
    ip netns exec $A tc qdisc del dev $VA root 2>/dev/null || true
    ip netns exec $B tc qdisc del dev $VB root 2>/dev/null || true
    ;;
  cut) ip -n $B link set $VB down ;;
  restore) ip -n $B link set $VB up ;;
  down)
    ip netns del $A 2>/dev/null || true
    ip netns del $B 2>/dev/null || true
    ;;
  *) sed -n '2,20p' "$0"; exit 2 ;;
esac
