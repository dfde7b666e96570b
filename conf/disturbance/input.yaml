# Offset-free MPC (default): an input offset (V for the paper's motors) estimated each sample from
# the last measured transition and held by the joint MLPs over the horizon.
_target_: nnmpc.estimation.InputDisturbance
weights: prior            # estimate with the weights in force before adapting (prior) or the adapted ones (posterior)
filter: 0.0               # beta in [0, 1): d(k) = beta d(k-1) + (1 - beta) estimate(k)
noise_scale: 1.5          # q > 0, input units: noise-adaptive gain K = q^2/(q^2 + s^2); null: the raw estimate
window: 16                # W >= 3 raw estimates the noise level s is taken over
