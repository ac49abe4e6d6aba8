#!/usr/bin/env bash
# Brings this host's part of a deployment up from a launch file:
#   launch/deploy.sh launch/local.toml                       # all on this host
#   launch/deploy.sh launch/zenoh-two-hosts.toml net-box --zenoh-listen tcp/0.0.0.0:7447
# Builds the release binary once, then runs the supervisor in the
# foreground: Ctrl-C or SIGTERM stops every process it started, in order.
# Any further arguments go to `graspline up` (--until-done, --logs DIR, ...).
set -euo pipefail
launch_file=${1:?usage: deploy.sh LAUNCH.toml [HOST] [graspline up flags...]}
host=${2:-local}
shift $(( $# >= 2 ? 2 : 1 ))
cd "$(dirname "$0")/.."
cargo build --release -p graspline
exec "${CARGO_TARGET_DIR:-target}/release/graspline" up "$launch_file" --host "$host" "$@"
