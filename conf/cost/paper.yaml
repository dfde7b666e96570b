# NMPC cost (SPEC §8): eq. [4] plus penalty forms of [6], the joint limits and (beyond the
# paper, on by default) the clearance D_O >= d_safe. `cost.clearance=false` is the paper-pure
# cost. The caller passes sample_time (and may pass n_joints, joint_limit_deg) at run time.
_target_: nnmpc.mpc.costs.build_cost
Q: 10.0                   # tracking weight
R: 0.9                    # obstacle weight
d_p_min: 0.0              # D_Pmin, m
d_p_max: 2.4              # D_Pmax, m
d_o_min: 0.0              # D_Omin, m
d_o_max: 1.2              # D_Omax, m
epsilon: 1.0e-3           # D_P = sqrt(|p - p_d|^2 + eps^2) - eps, m (0: the paper's kinked cost)
d_o_smoothing: 1.0e-3     # soft-min temperature of D_O over link-obstacle pairs, m (0: exact min)
velocity_limit_deg: 400.0 # |joint velocity| <= 400 deg/s [6] (null: no penalty)
velocity_weight: 10.0     # (rad/s)^-2
joint_limit_deg: 170.0    # |theta_i| <= 170 deg (null: no penalty)
joint_limit_weight: 1000.0  # rad^-2
n_joints: 4
clearance: true           # D_O >= d_safe penalty (beyond the paper)
d_safe: 0.05              # m
clearance_weight: 1.0e4   # m^-2
