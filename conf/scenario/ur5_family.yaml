# UR5, a scene family (README "Scene families"; nnmpc/scenarios/scene_family.py): per robot
# of a campaign, from (seed, robot), a random rectangle in a random plane within reach (centre in
# the box center_low-center_high, sides 0.15-0.30 m), traversed at 0.03-0.08 m/s after a 3 s hold
# for as many laps as fill the run; a static box and a sphere moving at 0.03-0.08 m/s, each put on
# the forearm (capsule 4, forearm_link) of that draw's obstacle-free motion, the sphere appearing
# mid-run 2-4 s before it crosses the forearm; and a plant mismatch drawn per robot (payload
# 0-2 kg, viscous friction x0.5-2, Coulomb 0-0.3 N m, armature x0.7-1.3, 0-1 kg picked up at
# 6-14 s). Base frame (base_link), z up, m.
_target_: nnmpc.scenarios.scene_family.scene_family
name: ur5_family
duration: 20.0
arm: ${robot}
family:
  center_low: [0.30, -0.25, 0.25]
  center_high: [0.55, 0.35, 0.60]
  side: [0.15, 0.30]
  speed: [0.03, 0.08]
  hold: 3.0
  z_min: 0.10
  link: 4                 # forearm_link's capsule from the elbow to wrist 1
  posture_gain: 0.0       # the UR5 runs without the posture term
  limit_margin: 0.05
  ik_tolerance: 0.002
  tool_margin: 0.12       # m between each obstacle and the tool path
  tries: 30
  placement_tries: 30
  sample_time: ${sample_time}
  box: {side: [0.08, 0.12], depth: [0.02, 0.05], path_fraction: [0.1, 0.9], start_margin: 0.02}
  sphere: {radius: [0.05, 0.08], speed: [0.03, 0.08], cross_fraction: [0.3, 0.9], lead: [2.0, 4.0], window: 1.0,
          appear_margin: 0.10}
theta0: ${robot.theta0}
mismatch:
  payload: {uniform: [0.0, 2.0]}
  viscous_scale: {uniform: [0.5, 2.0]}
  armature_scale: {uniform: [0.7, 1.3]}
  coulomb: {uniform: [0.0, 0.3]}
  pickup: {time: {uniform: [6.0, 14.0]}, mass: {uniform: [0.0, 1.0]}}
mass_change: null
mass_delta: null
faults: {}
seed: ${seed}
