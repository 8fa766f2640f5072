# The graph of bringup (wtp_meta/bringup) for a regular ROS 2 Jazzy install, where ros2launch exists:
#
#   ros2 launch wtp_meta wtp.launch.yaml env:=maze ensemble:=<run>/ensemble.pt \
#       meta_policy:=<run>/meta_policy.pt key_file:=<a 0600 file of 64 hex digits>
#
# The same four nodes with the same parameters as `bringup --mode processes`; the serving nodes
# respawn (launch has no per-window budget: bringup's --respawn-burst/--respawn-window stay
# bringup's). The run's key comes from key_file, named to every node in WTP_GRAPH_KEY_FILE, never as
# a parameter; an empty key_file runs the graph unauthenticated (docs/ros.md, "Trust boundary").
# The meta-MDP settings must be the training run's (bringup reads them from the run's
# artefacts.json; here pass alpha, horizons, ... yourself when they are not the env's defaults).
# Launch is not installable from the PyPI wheels used here, so this file cannot run on this
# machine: tests/meta/test_launch_file.py parses it and checks it against bringup's node table
# and the nodes' parameter dataclasses.
launch:
  - arg: {name: env, default: maze}
  - arg: {name: ensemble}
  - arg: {name: meta_policy}
  - arg: {name: episodes, default: "10"}
  - arg: {name: seed, default: "0"}
  - arg: {name: noise, default: "0.0"}
  - arg: {name: id_fraction, default: "0.5"}
  - arg: {name: dynamics, default: static}
  - arg: {name: record_dir, default: ""}
  - arg: {name: key_file, default: ""}
  - set_env: {name: WTP_GRAPH_KEY_FILE, value: $(var key_file)}
  - set_env: {name: ROS_AUTOMATIC_DISCOVERY_RANGE, value: LOCALHOST}
  - node:
      pkg: wtp_sim
      exec: sim_node
      name: wtp_sim
      respawn: "true"
      respawn_delay: 1.0
      param:
        - {name: env, value: $(var env)}
        - {name: seed, value: $(var seed)}
        - {name: noise, value: $(var noise)}
        - {name: id_fraction, value: $(var id_fraction)}
        - {name: dynamics, value: $(var dynamics)}
  - node:
      pkg: wtp_planner
      exec: planner_node
      name: wtp_planner
      respawn: "true"
      respawn_delay: 1.0
      param:
        - {name: env, value: $(var env)}
        - {name: dynamics, value: $(var dynamics)}
  - node:
      pkg: wtp_reactive
      exec: reactive_node
      name: wtp_reactive
      respawn: "true"
      respawn_delay: 1.0
      param:
        - {name: env, value: $(var env)}
        - {name: ensemble, value: $(var ensemble)}
  - node:
      pkg: wtp_meta
      exec: arbiter_node
      name: wtp_arbiter
      output: screen
      param:
        - {name: env, value: $(var env)}
        - {name: ensemble, value: $(var ensemble)}
        - {name: meta_policy, value: $(var meta_policy)}
        - {name: dynamics, value: $(var dynamics)}
        - {name: episodes, value: $(var episodes)}
        - {name: seed, value: $(var seed)}
        - {name: record_dir, value: $(var record_dir)}
