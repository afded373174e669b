#!/usr/bin/env bash
# Run every test of the suite with the project's DDS settings (sourced by `make test`).
# A per-run ROS_DOMAIN_ID keeps parallel runs from talking to each other.
set -uo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( (RANDOM % 100) + 1 ))}"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export FASTRTPS_DEFAULT_PROFILES_FILE="$ROOT/config/dds/fastdds_profile.xml"
export PYTHONDONTWRITEBYTECODE=1
echo "[tests] ROS_DOMAIN_ID=$ROS_DOMAIN_ID"
# --reruns 1: a failed test runs once more (real-time tests on a noisy 2-core VM); the rerun
# is reported as R in the progress, named in the short summary (-rR) and counted in the last line.
python -m pytest -p no:cacheprovider --import-mode=importlib --reruns 1 -rR src/*/test tests "$@"
