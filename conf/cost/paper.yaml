# NMPC cost (docs/model.md#nmpc): eq. [4] plus penalty forms of [6], the joint limits and (beyond the paper,
# on by default) the clearance D_O >= d_safe. Each term is a class with its weight and constants;
# the robot's joint and velocity limits and the sample time are bound at run time.
# `cost.terms.clearance=null` is the paper-pure cost; `cost.terms.<name>=null` drops any term.
terms:
  tracking:                 # Q (e^D_P - e^D_Pmin) / (e^D_Pmax - e^D_Pmin)
    _target_: nnmpc.mpc.costs.TrackingCost
    weight: ${nnmpc.default:} # Q
    d_min: ${nnmpc.default:} # D_Pmin, m
    d_max: ${nnmpc.default:} # D_Pmax, m
    epsilon: ${nnmpc.default:} # D_P = sqrt(|p - p_d|^2 + eps^2) - eps, m (0: the paper's kinked cost)
  obstacle:                 # R (e^-D_O - e^-D_Omax) / (e^-D_Omin - e^-D_Omax)
    _target_: nnmpc.mpc.costs.ObstacleCost
    weight: ${nnmpc.default:} # R
    d_min: ${nnmpc.default:} # D_Omin, m
    d_max: ${nnmpc.default:} # D_Omax, m
    smoothing: ${nnmpc.default:} # soft-min temperature of D_O over capsule-obstacle pairs, m (0: exact min)
  joint_velocity:           # |joint velocity| <= limit [6]
    _target_: nnmpc.mpc.costs.JointVelocityPenalty
    limit_deg: ${nnmpc.default:} # deg/s for every joint; null: the robot's URDF limits (400 deg/s for paper4dof)
    weight: ${nnmpc.default:} # (rad/s)^-2
  joint_limits:             # the robot's joint limits (URDF), per joint
    _target_: nnmpc.mpc.costs.JointLimitPenalty
    weight: ${nnmpc.default:} # rad^-2
    margin: ${nnmpc.default:} # rad kept inside each limit (0.1 keeps plans off the plant's hard stops; it moves S1 by 1 %, S4 by 3 %: the solver's trial plans come near the limits)
  clearance:                # D_O >= d_safe (beyond the paper)
    _target_: nnmpc.mpc.costs.ClearancePenalty
    d_safe: ${nnmpc.default:} # m
    weight: ${nnmpc.default:} # m^-2
  posture:                  # null-space pull toward a nominal posture (redundancy)
    _target_: nnmpc.mpc.costs.PostureCost
    weight: ${nnmpc.default:} # rad^-2 (1 rad off on one joint costs what 1 mm of tracking error does)
    nominal: ${nnmpc.default:} # rad per joint; null: the robot's theta0
    joint_weights: ${nnmpc.default:} # per joint >= 0; null: 1 each
    active: ${nnmpc.default:} # auto: on for arms with more joints than the 6 of a pose (the Panda), off otherwise; true | false
# Optional: the tool's z axis within a cone around a direction (off by default), e.g.
#   +cost.terms.orientation='{_target_: nnmpc.mpc.costs.ToolOrientationPenalty, direction: [0, 0, -1], half_angle_deg: 20, weight: 10}'
