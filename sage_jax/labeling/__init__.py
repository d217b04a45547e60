"""Semi-automatic stage labeling (DESIGN §4); the CLI is ``python -m sage_jax.label``.

soft_labels  soft labels across stage boundaries (δ in seconds -> frames)
coreset      episode coverage Δ, core-set radius ψ, greedy selection (jitted, blockwise)
features     frame features of the diffusion-only encoder
selection    `label select`: active (core-set) or random choice of episodes to label
boundaries   stage boundaries <-> labels; `label import` from CSV/JSON
server       `label serve`: the labeling page (static/label.html)
autolabel    the encoder and auto-label model roles, trained with sage_jax.training.loop
apply        `label apply`: the scanned recurrence over unlabeled episodes -> source=auto labels
smoothing    offline forward–backward / Viterbi with a left-to-right or cyclic stage prior
report       `label report`: accuracy vs ground truth, mislabeled episodes, PNG timelines
workspace    relabeling workspaces (`label fork`), ground truth kept aside, the to-label list
model_io     rebuild a model from a training workdir
plots        PIL line charts for the ablation figure
"""
