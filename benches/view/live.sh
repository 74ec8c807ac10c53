#!/bin/bash
# The live figures of BENCHMARKS.md's "A live watch of a large fleet": wedge-100
# realtime on one session for 20 s, without a watch, with a watch and no client,
# with a client of the layout's channels, and with a client of every channel
# (client.py, which needs `pip install websockets`). SC= and DUR= change the
# scenario and the duration; FORMATION= the binary (target/release by default).
set -u
here=$(cd "$(dirname "$0")" && pwd)
B=${FORMATION:-$here/../../target/release/formation}
D=${DUR:-20}
SC=${SC:-wedge-100}
out=${OUT:-/tmp/formation-view}; rm -rf $out; mkdir -p $out
run() { # name, extra args..., client mode
  name=$1; shift; mode=$1; shift
  port=$((20000 + RANDOM % 20000))
  args=(run --scenario $SC --clock realtime --one-session --duration $D --controller switching --json --out $out/$name)
  if [ "$mode" != none ]; then args+=(--foxglove 127.0.0.1:$port); fi
  FORMATION_LOCAL_PORT=$((40000 + RANDOM % 20000)) /usr/bin/time -f "%U %S %e" -o $out/$name.time $B "${args[@]}" > $out/$name.json 2> $out/$name.err &
  pid=$!
  if [ "$mode" = layout ] || [ "$mode" = all ]; then
    python3 $here/client.py 127.0.0.1:$port $((D+20)) $mode $out/$name.client.json &
  fi
  wait $pid; wait
  sleep 1
  cpu=$(awk '{print $1+$2}' $out/$name.time)
  misses=$(python3 -c "import json;r=json.load(open('$out/$name/runtime.json'));print(sum(x.get('deadline_misses',0) for x in r))" 2>/dev/null)
  client=""
  [ -f $out/$name.client.json ] && client=$(python3 -c "import json;c=json.load(open('$out/$name.client.json'));print('frames/s %.0f bytes/s %.2f MB topics %d over %.0f s' % (c['frames_per_s'], c['bytes_per_s']/1e6, c['topics'], c['seconds']))")
  echo "$name: cpu ${cpu}s misses $misses $client | $(grep 'samples shown' $out/$name.err)"
}
run plain none
run idle idle
run layout layout
run all all
