#!/usr/bin/env bash
# Regenerate every committed result under results/, stage by stage.
#
#   bash results/regenerate.sh               # every stage, in order
#   bash results/regenerate.sh lti dqn       # only the stages named
#
# Every stage resumes: runs already complete in the store (results/runs, results/sweeps) are
# skipped, so an interrupted regeneration picks up where it stopped. The stages that write
# committed files (calibration, leaderboard, figures, fidelity, gridworld, sensitivity,
# robustness) are the last of their kind, after the runs they read. Wall times are for one
# 2-core machine.
set -euo pipefail
cd "$(dirname "$0")/.."

stage_calibration() {  # ~25 min: the calibration sweeps and the claims runs of both presets
  for sweep in reward qpf rpf shield; do
    flightbench sweep "scenarios/calibration-$sweep.yaml"
  done
  flightbench run scenarios/claims-benchmark.yaml scenarios/claims-thesis.yaml
  flightbench calibration --out results/calibration
}

stage_lti() {  # ~3 min: tabular, the thesis protocol (3000 episodes), both LTI backends
  flightbench run scenarios/thesis-nominal-tabular.yaml scenarios/thesis-validation-tabular.yaml \
    --set 'backends=[lti-thesis, lti-jsbsim]'
  # the same under the thesis preset, on the published models
  for case in nominal validation; do
    flightbench run "scenarios/thesis-$case-tabular.yaml" --set preset=thesis \
      --set "name=thesis-$case-tabular-thesis-preset" --set 'backends=[lti-thesis]'
  done
}

stage_references() {  # ~12 min: hold-trim, random, LQR, MPC and oracle on every backend
  flightbench baseline
}

stage_sensitivity() {  # ~30 min: the flight sensitivity sweep (1860 lock-step runs), both presets
  flightbench sweep scenarios/sweep-lti-sensitivity.yaml
  flightbench plot --what sensitivity --sweep sweep-lti-sensitivity --out results/sensitivity
  flightbench sweep scenarios/sweep-lti-sensitivity.yaml --set preset=thesis \
    --set name=sweep-lti-sensitivity-thesis
  flightbench plot --what sensitivity --sweep sweep-lti-sensitivity-thesis --out results/sensitivity
}

stage_gridworld() {  # ~3 min
  flightbench gridworld --sensitivity --out results/gridworld
}

stage_dqn() {  # ~12 min: DQN on the thesis model, the 60-episode protocol
  for case in nominal validation; do
    flightbench run "scenarios/thesis-$case-dqn.yaml" --set "name=thesis-$case-dqn-short" \
      --set 'backends=[lti-thesis]' --set protocol.episodes=60 --set protocol.greedy_every=20 \
      --set protocol.greedy_last=10 --set protocol.checkpoint_every=0
  done
}

stage_dqn200() {  # ~30 min: DQN on the thesis model, 200 episodes
  for case in nominal validation; do
    flightbench run "scenarios/thesis-$case-dqn.yaml" --set "name=thesis-$case-dqn-200" \
      --set 'backends=[lti-thesis]' --set protocol.episodes=200 --set protocol.greedy_every=50 \
      --set protocol.greedy_last=20 --set protocol.checkpoint_every=50
  done
}

stage_jsbsim() {  # ~15 min: the short protocol on JSBSim and its like-for-like LTI rows
  for case in nominal validation; do
    flightbench run "scenarios/thesis-$case-tabular.yaml" \
      --set "name=thesis-$case-tabular-jsbsim-short" --set 'backends=[jsbsim]' \
      --set protocol.episodes=100 --set protocol.greedy_last=10 \
      --set 'protocol.decay_at=[30, 60]' --set protocol.checkpoint_every=25
    flightbench run "scenarios/thesis-$case-tabular.yaml" --set "name=thesis-$case-tabular-short" \
      --set 'backends=[lti-thesis, lti-jsbsim]' --set protocol.episodes=100 \
      --set protocol.greedy_last=10 --set 'protocol.decay_at=[30, 60]' \
      --set protocol.checkpoint_every=25
    flightbench run "scenarios/thesis-$case-dqn.yaml" --set "name=thesis-$case-dqn-short" \
      --set 'backends=[jsbsim]' --set 'agents.0.safety=[none]' --set protocol.episodes=60 \
      --set protocol.greedy_every=20 --set protocol.greedy_last=10 \
      --set protocol.checkpoint_every=0
  done
}

stage_jsbsim60() {  # ~45 min (DQN) + many hours (tabular): JSBSim at 60 Hz, the linear protocols
  # 60 Hz: the fidelity report's replay error is under 1 ft of altitude over 100 s (section 5).
  flightbench baseline --backends jsbsim --vt 900 500 --h 20000 10000 --rate-hz 60
  for case in nominal validation; do
    flightbench run "scenarios/thesis-$case-dqn.yaml" --set "name=thesis-$case-dqn-short-60hz" \
      --set 'backends=[jsbsim]' --set env.rate_hz=60 --set protocol.episodes=60 \
      --set protocol.greedy_every=20 --set protocol.greedy_last=10 \
      --set protocol.checkpoint_every=0
  done
  for case in nominal validation; do  # 25 runs of 3000 episodes each (resumable)
    flightbench run "scenarios/thesis-$case-tabular.yaml" --set "name=thesis-$case-tabular-60hz" \
      --set 'backends=[jsbsim]' --set env.rate_hz=60
  done
}

stage_filter() {  # ~40 min (lti-thesis) + ~60 min (jsbsim): none, backtracking and the filter
  flightbench run scenarios/safety-filter-900.yaml scenarios/safety-filter-500.yaml
}

stage_safety() {  # ~45 min: flightbench safety-check on JSBSim, every mechanism x policy x condition
  # The filter over 100 episodes each, none and backtracking over 20; one file per case.
  mkdir -p results/safety
  for vt_h in "900 20000" "500 10000"; do
    set -- $vt_h
    for policy in random bang-bang adversary; do
      for mechanism in filter backtracking none; do
        episodes=100; [ "$mechanism" != filter ] && episodes=20
        flightbench safety-check --backend jsbsim --vt "$1" --h "$2" --mechanism "$mechanism" \
          --policy "$policy" --episodes "$episodes" --seed 0 \
          > "results/safety/jsbsim-vt$1-$mechanism-$policy.txt"
      done
      # the shield at the benchmark preset's threshold, the band edge
      flightbench safety-check --backend jsbsim --vt "$1" --h "$2" --mechanism backtracking \
        --u-high 35.3 --policy "$policy" --episodes 20 --seed 0 \
        > "results/safety/jsbsim-vt$1-backtracking-u35.3-$policy.txt"
    done
  done
}

stage_robustness() {  # ~25 min + ~2 h + ~1.5 h: each stored policy flown on its eval seeds
  # in none, light, moderate and severe turbulence (resumes): the filter-500 runs and the
  # 500 ft/s reference rows on JSBSim; the JSBSim 60 Hz DQN and tabular runs and the 60 Hz
  # reference rows (both thesis conditions and the trim grid's nine points); the tabular
  # thesis protocol on both linear backends and their reference rows; the trim grid's learners
  flightbench robustness --results results/runs --out results/robustness \
    --levels none light moderate severe --workers 2 \
    --runs 'safety-filter-500__jsbsim__*' 'classical__jsbsim__vt500-h10000__*' \
    'thesis-*-dqn-short-60hz__jsbsim__*' 'thesis-*-tabular-60hz__jsbsim__*' \
    'classical-60hz__jsbsim__*' 'thesis-*-tabular__lti-*' 'classical__lti-*' \
    'jsbsim-trim-sweep__jsbsim__*'
}

stage_reports() {  # ~5 min: transfer, fidelity, leaderboard, figures (the committed ones)
  flightbench transfer --out results/fidelity
  flightbench fidelity --out results/fidelity \
    --transfer-results results/fidelity/transfer.json
  # the whole store is the whole leaderboard here; one table regenerated in a fresh store
  # is merged into the published one with --update instead (results/README.md)
  flightbench leaderboard --publish --replace-all --transfer results/fidelity/transfer.json
  flightbench plot --what runs --out results/figures
  flightbench plot --what pareto --out results/figures
}

stage_trimgrid() {  # ~2 h: the reduced trim grid's learners (90 runs) and reference rows, 60 Hz
  flightbench run scenarios/jsbsim-trim-sweep.yaml
  flightbench baseline --backends jsbsim --rate-hz 60 \
    --vt 500 700 900 500 700 900 500 700 900 \
    --h 10000 10000 10000 15000 15000 15000 20000 20000 20000
}

stage_modes() {  # ~1 min: the longitudinal modes of JSBSim's F-16 on the reduced trim grid,
  # beside the leaderboard's rows at each point at 60 Hz (the trimgrid and jsbsim60 stages)
  flightbench modes --rate-hz 60 --results results/runs --out results/trim-grid
}

stage_site() {  # ~10 s: the static site, and the screenshot of its index (Debian's chromium)
  site=$(mktemp -d)/site
  flightbench site --out "$site"
  chromium --headless --no-sandbox --hide-scrollbars --window-size=1280,900 \
    --screenshot=results/site-screenshot.png "file://$site/index.html"
}

stages=("$@")
if [ ${#stages[@]} -eq 0 ]; then
  stages=(calibration lti references sensitivity gridworld jsbsim jsbsim60 dqn dqn200 filter safety
          trimgrid robustness reports modes site)
fi
for stage in "${stages[@]}"; do
  echo "== $(date -u +%H:%M:%S) stage $stage"
  "stage_$stage"
done
echo "== $(date -u +%H:%M:%S) done"
