#!/usr/bin/env bash
# Brings this host's part of a deployment up from a launch file:
#   launch/deploy.sh launch/local.toml            # everything, this host
#   launch/deploy.sh launch/zenoh-two-hosts.toml net-box
# Builds the release binary once, then runs the supervisor in the
# foreground (Ctrl-C or SIGTERM stops every process it started, in order).
set -euo pipefail
launch_file=${1:?usage: deploy.sh LAUNCH.toml [HOST]}
host=${2:-local}
cd "$(dirname "$0")/.."
cargo build --release -p graspline
exec "${CARGO_TARGET_DIR:-target}/release/graspline" up "$launch_file" --host "$host"
