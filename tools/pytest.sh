#!/usr/bin/env bash
# Run pytest with the given interpreter, bounded in time, with DDS kept on this machine.
#
# usage: tools/pytest.sh PYTHON [pytest arguments...]
#
# pytest's exit code 5 (no tests collected) is reported and treated as success, so that a suite
# whose files do not exist yet does not fail the build. The whole run is bounded by
# $POSE_INTERP_TEST_TIMEOUT_S (default 3600 s, under CI's 90 minutes: the suite grew to about
# 1200 tests, and under other work's load it ran past the former 1500 s) so that a hung ROS
# process cannot stall CI.
set -uo pipefail

python=${1:?usage: tools/pytest.sh PYTHON [pytest arguments...]}
shift
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
timeout_s=${POSE_INTERP_TEST_TIMEOUT_S:-3600}

timeout -k 10 "$timeout_s" "$python" -m pytest "$@"
rc=$?
case $rc in
    0) ;;
    5) echo 'pytest: no tests were collected (exit 5); nothing to run yet, treated as success'
       rc=0 ;;
    124|137) echo "error: pytest did not finish within ${timeout_s} s and was stopped" >&2 ;;
    *) echo "error: pytest failed (exit $rc)" >&2 ;;
esac
exit $rc
