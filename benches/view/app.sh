#!/bin/bash
# A live watch in a real app: SC (wedge-100 by default) in real time on one
# session for DUR seconds (300) with Lichtblick's web build in
# headless Chromium on the fleet layout the watch writes for SC (app.py). APP=
# the built app's directory (Lichtblick: `yarn web:build:prod`, web/.webpack);
# TC= a control period for the fleet; OUT= where the run, the app's samples and
# its screenshot go; GC=0 does not force the tab's garbage collection before each
# heap reading. Needs Chromium and `pip install websockets`.
set -eu
here=$(cd "$(dirname "$0")" && pwd)
B=${FORMATION:-$here/../../target/release/formation}
APP=${APP:?set APP to the directory of the web build}
SC=${SC:-wedge-100}
D=${DUR:-300}
out=${OUT:-/tmp/formation-app}/$SC; rm -rf $out; mkdir -p $out
port=$((20000 + RANDOM % 20000))
$B watch --scenario $SC --layout $out/layout.json > /dev/null
args=(run --scenario $SC --clock realtime --one-session --duration $D --controller switching
      --json --out $out/run --foxglove 127.0.0.1:$port)
[ -n "${TC:-}" ] && args+=(--tc $TC)
FORMATION_LOCAL_PORT=$((40000 + RANDOM % 20000)) $B "${args[@]}" > $out/run.json 2> $out/run.err &
pid=$!
sleep 3
# The app watches for all but the last 10 s of the run.
python3 $here/app.py "$APP" ws://127.0.0.1:$port $out/layout.json $((D - 10)) $out/app | tee $out/app.log
wait $pid
misses=$(python3 -c "import json;r=json.load(open('$out/run/runtime.json'));print(sum(x.get('deadline_misses',0) for x in r))")
echo "$SC: misses $misses | $(grep 'samples shown' $out/run.err) | app: $out/app.png, $out/app.json"
