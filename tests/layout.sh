#!/usr/bin/env bash
# Moves the tests into folders that mirror the packages (issue 23); run once, from the repository
# root, on a clean tree after every branch is merged, then commit. Not run by anything else.
#
#   tests/proto/     proto/: messages, frames, the cell description
#   tests/policy/    policy/: rules, search, features, GNNs, training, evaluation, the planner
#   tests/service/   service/: the decision service, serve, fleets, roll-out, security
#   tests/clients/   clients/: the client, its CLI, the ROS 2 bridge
#   tests/plugins/   plugins/: perception, motion, cells, the template distribution
#   tests/pickgraph/ pickgraph/: the CLI as a whole, the demo's episode, viewing, experiments, deployment
#
# Fast against slow is the markers' job, not the folders': `pytest -m "not zenoh and not subprocess"`.
# What stays in tests/: conftest.py (fixtures, markers; pytest finds it above every folder),
# helpers.py (`from tests.helpers import ...`), and the cases shared with benchmarks/
# (frame_cases.py, clearance_check.py: benchmarks import them as tests.frame_cases, tests.clearance_check).
set -euo pipefail
cd "$(dirname "$0")/.."

declare -A FOLDER=(
  [test_cell]=proto
  [test_proto]=proto

  [test_commands]=policy
  [test_features]=policy
  [test_generator]=policy
  [test_hot_path]=policy
  [test_metrics]=policy
  [test_past_the_paper]=policy
  [test_physical]=policy
  [test_planner]=policy
  [test_rules]=policy
  [test_set_aside]=policy
  [test_stack_conv]=policy
  [test_training]=policy

  [test_fleet]=service
  [test_fleet_hosts]=service
  [test_frames_fuzz]=service
  [test_operations]=service
  [test_rollout]=service
  [test_security]=service
  [test_serve]=service
  [test_service]=service

  [test_cli_errors]=clients
  [test_client]=clients
  [test_ros2_bridge]=clients
  [test_ros2_recording]=clients
  [test_ros2_types]=clients
  [test_rotation]=clients

  [test_motion]=plugins
  [test_perception]=plugins
  [test_plugin_template]=plugins
  [test_sapien]=plugins
  [test_urdf_arm]=plugins

  [test_bad_invocations]=pickgraph
  [test_closed_loop]=pickgraph
  [test_deploy]=pickgraph
  [test_episode]=pickgraph
  [test_experiments]=pickgraph
  [test_plugin_check]=pickgraph
  [test_recording_demo]=pickgraph
  [test_settings_once]=pickgraph
  [test_viewing]=pickgraph
)

# Every test module is classified: a new one added since this list was written stops the move.
for path in tests/test_*.py; do
  name=$(basename "$path" .py)
  [[ -n ${FOLDER[$name]:-} ]] || { echo "layout.sh: $path has no folder; add it to FOLDER" >&2; exit 1; }
done

for folder in $(printf '%s\n' "${FOLDER[@]}" | sort -u); do
  mkdir -p "tests/$folder"
  touch "tests/$folder/__init__.py"  # packages: tests.<folder>.test_x, as tests.test_x was
  git add "tests/$folder/__init__.py"
done

for name in "${!FOLDER[@]}"; do
  [[ -f tests/$name.py ]] || continue  # removed since this list was written
  git mv "tests/$name.py" "tests/${FOLDER[$name]}/$name.py"
done

# One level deeper: a test module's own path to the repository root (tests.helpers.REPO is unchanged).
for name in "${!FOLDER[@]}"; do
  file="tests/${FOLDER[$name]}/$name.py"
  [[ -f $file ]] && sed -i 's/Path(__file__)\.resolve()\.parents\[1\]/Path(__file__).resolve().parents[2]/g' "$file"
done

# Imports of one test module from another, and mentions of the old paths in code and documents
# (CHANGELOG.md is history and keeps them).
for name in "${!FOLDER[@]}"; do
  folder=${FOLDER[$name]}
  for file in $(git grep -lE "tests[./]$name\b" -- ':!CHANGELOG.md' ':!tests/layout.sh' || true); do
    sed -i -E "s#\btests\.$name\b#tests.$folder.$name#g; s#\btests/$name\.py\b#tests/$folder/$name.py#g" "$file"
  done
done

# New module paths sort imports differently, and longer paths may need wrapping.
.venv/bin/python -m ruff check --fix --select I -q .
.venv/bin/python -m ruff format -q .

echo "layout.sh: moved; now run ruff check, mypy and the suite, then commit" >&2
git status --short | sed -n '1,80p'
