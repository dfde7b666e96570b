# Offset-free MPC (default): an input offset (V for the paper's motors) estimated each sample from
# the last measured transition and held by the joint MLPs over the horizon.
_target_: nnmpc.estimation.InputDisturbance
weights: ${nnmpc.default:} # estimate with the weights in force before adapting (prior) or the adapted ones (posterior)
filter: ${nnmpc.default:} # beta in [0, 1): d(k) = beta d(k-1) + (1 - beta) estimate(k)
noise_scale: ${nnmpc.default:} # q > 0, input units: noise-adaptive gain K = q^2/(q^2 + s^2); null: the raw estimate
window: ${nnmpc.default:} # W >= 3 raw estimates the noise level s is taken over
