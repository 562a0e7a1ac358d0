# The fit-checked decode of point cloud to CAD (decode=fit; deepcad_lit/lit/fit.py): candidate
# vectors from these sources, each built and placed on the input, the nearest to the input
# cloud in Chamfer distance kept. task=pc2cad and task=evaluate_pc2cad read it as `fit`.
sources: [rules, argmax, retrieval, noise, nbest]   # candidate sources, in this order
candidates: 32    # at most this many distinct vectors per input
retrieval: 16     # training models nearest to z in the latent space (needs the index)
noise_scales: [0.05, 0.1, 0.2]   # z + N(0, s^2), clipped to [-1, 1], rules-decoded
noise_draws: 4    # per scale
nbest: 8          # the decoder's next most probable vectors after its argmax
n_points: 1000    # points sampled on each candidate (their own draw: seed)
seed: 1
time_limit: 12    # seconds of building per input (null: none); the last candidates go first
timeout: 10       # seconds per candidate
