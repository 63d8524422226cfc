# The shipped region scorer (horyon/assets/horyon-region-scorer.safetensors), trained on this CPU.
# It picks the prompted object among the depth proposals of a view (--crop self, localiser.proposals=depth).
# Data: the localiser's synthetic training scenes (docs/MODEL_CARD.md "The localiser"):
#   horyon synth --out data/loc-train --scenes 500 --views-per-scene 4 --seed 21 --targets-per-scene 4 \
#     --distractors 4 10 --confusers 0.5 --pairs 10 --workers 2
data: [data/loc-train]
output_dir: runs/region-scorer
steps: 3000
batch_size: 64
lr: 1.0e-3
weight_decay: 1.0e-4
camera_look: 0.5
min_iou: 0.5
save_every: 500
seed: 0
mix:
  negative: 0.25
  misleading: 0.15
  min_visib: 0.1
  kind_weights: [0.6, 0.2, 0.2]
  rename: 0.5  # half the standard and misleading prompts name a random ImageNet noun instead (docs/MODEL_CARD.md)
model:
  image_size: 320
  cnn_strides: [8]
  hidden: 128
  members: 4  # four heads, each on its own batches, averaged at the logits (docs/MODEL_CARD.md)
