# The shipped whole-image localiser (horyon/assets/horyon-localiser.safetensors), trained on this CPU.
# Data (both made by `horyon synth`, see docs/MODEL_CARD.md "The localiser"):
#   horyon synth --out data/loc-train --scenes 500 --views-per-scene 4 --seed 21 --targets-per-scene 4 \
#     --distractors 4 10 --confusers 0.5 --pairs 10 --workers 2
#   horyon synth --out data/loc-val --scenes 40 --views-per-scene 3 --seed 97 --targets-per-scene 4 \
#     --distractors 4 10 --confusers 0.5 --pairs 10 --workers 2
data: [data/loc-train]
val_data: data/loc-val
output_dir: runs/localiser
steps: 2000
batch_size: 32
lr: 1.0e-3
min_lr: 5.0e-5
weight_decay: 1.0e-4
lambda_dice: 1.0
lambda_peak: 1.0
val_every: 1000
save_every: 250
seed: 0
mix:
  negative: 0.25
  misleading: 0.15
  min_visib: 0.1
  kind_weights: [0.6, 0.2, 0.2]
model:
  image_size: 320
  fusion_dim: 96
  fusion_layers: 2
  fusion_heads: 4
  fusion_ffn_dim: 192
  decoder_channels: [64, 32]
