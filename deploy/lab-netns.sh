#!/usr/bin/env bash
# The two hosts of deploy/README.md as network namespaces on one machine (needs root):
#   NAME-robot       192.0.2.1   (the robot host)
#   NAME-perception  192.0.2.2   (the perception host)
# joined by one virtual cable (a veth pair). 192.0.2.0/24 is TEST-NET-1 (RFC 5737): for
# documentation only, never routed, and only these two namespaces hold it.
#
#   deploy/lab-netns.sh up NAME      then: ip netns exec NAME-robot kobo up ...
#   deploy/lab-netns.sh down NAME
set -euo pipefail
command=${1:?usage: lab-netns.sh up|down NAME}
name=${2:-kobo}
robot="${name}-robot"
perception="${name}-perception"
case "$command" in
  up)
    ip netns add "$robot"
    ip netns add "$perception"
    ip link add eth0 netns "$robot" type veth peer name eth0 netns "$perception"
    ip -n "$robot" addr add 192.0.2.1/24 dev eth0
    ip -n "$perception" addr add 192.0.2.2/24 dev eth0
    for ns in "$robot" "$perception"; do
      ip -n "$ns" link set eth0 up
      ip -n "$ns" link set lo up
    done
    ;;
  down)
    ip netns del "$robot" 2>/dev/null || true
    ip netns del "$perception" 2>/dev/null || true
    ;;
  *)
    echo "usage: lab-netns.sh up|down NAME" >&2
    exit 2
    ;;
esac
