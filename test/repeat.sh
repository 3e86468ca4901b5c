#!/usr/bin/env bash
# Run the ROS tiers N times and print the failure count per test (issue 16.4).
#
#   test/repeat.sh N [--hog [K]] [PYTEST_ARGS...]
#
# N          how many runs, one after the other.
# --hog [K]  keep K busy-looping processes running meanwhile (default: one per core), the
#            "loaded machine" of the issue.
# PYTEST_ARGS  modules or -k expressions instead of the ROS tiers (the modules that start
#            DDS); anything pytest takes.
#
# Each run writes a JUnit XML file to out/repeat/<time>/run-<i>.xml, its output to
# run-<i>.log and its node logs under tmp-<i>/; the table at the end counts, per test, the runs in which it failed or
# errored (a skip is listed apart, with its reason). The exit status is 0 when no test failed.
# Every ROS test picks its own ROS_DOMAIN_ID (lease_domains); the variables below keep any
# process this script starts on loopback.
set -euo pipefail
cd "$(dirname "$0")/.."

if [ $# -lt 1 ] || ! [[ $1 =~ ^[0-9]+$ ]] || [ "$1" -lt 1 ]; then
  echo "usage: test/repeat.sh N [--hog [K]] [PYTEST_ARGS...]" >&2
  exit 2
fi
runs=$1
shift
hogs=0
if [ "${1:-}" = "--hog" ]; then
  shift
  hogs=$(nproc)
  if [[ ${1:-} =~ ^[0-9]+$ ]]; then
    hogs=$1
    shift
  fi
fi
modules=("$@")
if [ ${#modules[@]} -eq 0 ]; then
  modules=(test/test_ros_nodes.py test/test_rig_nodes.py test/test_controller_abuse.py
           test/test_recorder_node.py test/test_node_params.py test/test_bench_demo.py
           test/test_soak.py test/test_rosbag_mcap.py test/test_realtime_rig.py
           test/test_rigcheck.py)
fi
python=.venv/bin/python
[ -x "$python" ] || python=python3
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-180}

out=out/repeat/$(date -u +%Y%m%d_%H%M%S)
mkdir -p "$out"
hog_pids=()
stop_hogs() {
  for pid in "${hog_pids[@]}"; do
    kill "$pid" 2>/dev/null || true
  done
}
trap stop_hogs EXIT
for _ in $(seq 1 "$hogs"); do
  "$python" -c 'while True: pass' &
  hog_pids+=($!)
done

echo "repeat: $runs runs of ${modules[*]}, $hogs hog processes, $(nproc) cores," \
     "load $(cut -d' ' -f1-3 /proc/loadavg); output in $out" >&2
for i in $(seq 1 "$runs"); do
  start=$(date +%s)
  status=0
  # Each run's temporary folders (node logs) are kept, its bags removed after the run.
  "$python" -m pytest -q -p no:cacheprovider --junitxml="$out/run-$i.xml" \
    --basetemp="$out/tmp-$i" "${modules[@]}" >"$out/run-$i.log" 2>&1 || status=$?
  find "$out/tmp-$i" -name '*.mcap' -delete 2>/dev/null || true
  echo "run $i/$runs: exit $status in $(( $(date +%s) - start )) s," \
       "load $(cut -d' ' -f1-3 /proc/loadavg)" >&2
done
stop_hogs

"$python" - "$out" "$runs" "$hogs" <<'EOF'
"""Count, per test, the runs in which it failed (JUnit XML of each run)."""
import collections
import pathlib
import sys
import xml.etree.ElementTree as ET

out, runs, hogs = pathlib.Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
failed, skipped, seen, times = collections.Counter(), {}, set(), []
first_message = {}
for i in range(1, runs + 1):
    path = out / f'run-{i}.xml'
    if not path.exists():
        failed['(run produced no report)'] += 1
        continue
    root = ET.parse(path).getroot()
    suites = [root] if root.tag == 'testsuite' else list(root)
    times.append(sum(float(s.get('time', 0)) for s in suites))
    for case in root.iter('testcase'):
        name = f"{case.get('classname', '')}::{case.get('name')}"
        seen.add(name)
        for tag in ('failure', 'error'):
            node = case.find(tag)
            if node is not None:
                failed[name] += 1
                words = ' '.join((node.get('message') or '').split())
                first_message.setdefault(name, (i, words[:160].replace('|', '/')))
        node = case.find('skipped')
        if node is not None:
            skipped.setdefault(name, (node.get('message') or '')[:120])
print(f'{runs} runs, {hogs} hog processes; {len(seen)} tests; '
      f'run time median {sorted(times)[len(times) // 2]:.0f} s' if times else 'no runs')
print(f"| test | failed / {runs} | first failure |")
print('|---|---|---|')
for name in sorted(seen | set(failed)):
    if failed[name]:
        run, message = first_message.get(name, (0, ''))
        print(f'| {name} | {failed[name]} | run {run}: {message} |')
print(f'| every other test ({len(seen - set(failed))}) | 0 | |')
for name, reason in sorted(skipped.items()):
    print(f'skipped: {name}: {reason}')
sys.exit(1 if failed else 0)
EOF
