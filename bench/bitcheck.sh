#!/usr/bin/env bash
# Run the shipped examples through the CLI with one venv and write their outputs to DIR;
# then compare two such DIRs byte for byte (issue 12's done-when: bit-identical summaries and
# trajectories before and after a change).
#
#   bench/bitcheck.sh run /work/venv OUT_MAIN [all|examples|sweeps]   # main's code (editable)
#   bench/bitcheck.sh run .venv OUT_MINE [all|examples|sweeps]        # this tree's code
#   bench/bitcheck.sh compare OUT_MAIN OUT_MINE    # exit 1 on any difference
#
# Cases: every examples/paper/*.toml and examples/faults/every-fault.toml with
# `cpih simulate --no-plots` (summary.json, trajectories.csv); small sweeps with `cpih sweep`
# (the CSV table, no --timings): paper-base's strategy grid on seed 0 at 40 rounds,
# distance.toml on seed 0 at 150 rounds, agreement.toml on seed 0 at 40 rounds, and
# evaluating.toml over dim 1,2 x box,ball at 5 rounds (the evaluating attacker is slow: its
# 3D runs did not finish in 7 minutes under load 8) and far-outliers.toml over dim 1,2,3 x
# box,ball x magnitude 1e3,-1e300 at its own 30 rounds, on seed 0 (the ball, 1D and 3D routes).
set -euo pipefail
here="$(cd "$(dirname "$0")/.." && pwd)"
mode="$1"
if [ "$mode" = run ]; then
  venv="$2"; out="$3"; what="${4:-all}"; mkdir -p "$out"
  cpih="$venv/bin/cpih"
  [ "$what" = sweeps ] || for f in "$here"/examples/paper/*.toml "$here"/examples/faults/every-fault.toml; do
    name="$(basename "$f" .toml)"
    "$cpih" simulate "$f" --out "$out/$name" --no-plots -q || echo "exit $? $name" >> "$out/exits.txt"
  done
  if [ "$what" = examples ]; then touch "$out/done"; exit 0; fi
  sw() { local name="$1"; shift; [ -z "${ONLY:-}" ] || [ "$ONLY" = "$name" ] || return 0; "$cpih" sweep "$@" --jobs 1 --no-progress --out "$out/sweep-$name.csv" \
          || echo "exit $? sweep-$name" >> "$out/exits.txt"; }
  sw strategies "$here/examples/sweeps/paper-base.toml" --seeds 1 --rounds 40 \
     --grid rule.name=cpih,cpih_self,centerpoint,vaidya_garg,wmsr,mean \
     --grid adversary.strategy=static,drift,hull_escape,equivocate,collude,mimic,random
  sw distance "$here/examples/sweeps/distance.toml" --seeds 1 --rounds 150 \
     --grid rule.name=cpih,cpih_self --grid adversary.strategy=static,drift,hull_escape
  sw agreement "$here/examples/sweeps/agreement.toml" --seeds 1 --rounds 40 \
     --grid rule.name=cpih,cpih_self,cpih_memory --grid adversary.strategy=static,equivocate
  sw evaluating "$here/examples/sweeps/evaluating.toml" --seeds 1 --rounds 5 \
     --grid dim=1,2 --grid imprecision.kind=box,ball
  sw far "$here/examples/sweeps/far-outliers.toml" --seeds 1 \
     --grid dim=1,2,3 --grid imprecision.kind=box,ball --grid adversary.params.magnitude=1e3,-1e300
  touch "$out/done"
elif [ "$mode" = compare ]; then
  # byte for byte, except summary.json's "elapsed_seconds" line (wall-clock time)
  a="$2"; b="$3"; bad=0
  for fa in $(cd "$a" && find . -type f \( -name summary.json -o -name '*.csv' -o -name exits.txt \) | sort); do
    if [ ! -f "$b/$fa" ]; then echo "MISSING $fa"; bad=1
    elif cmp -s <(grep -v '"elapsed_seconds":' "$a/$fa") <(grep -v '"elapsed_seconds":' "$b/$fa"); then
      echo "same    $fa"
    else echo "DIFFER  $fa"; bad=1; fi
  done
  for fb in $(cd "$b" && find . -type f \( -name summary.json -o -name '*.csv' -o -name exits.txt \) | sort); do
    [ -f "$a/$fb" ] || { echo "EXTRA   $fb"; bad=1; }
  done
  exit $bad
fi
