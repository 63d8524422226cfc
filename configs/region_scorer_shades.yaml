# A region-scorer variant measured in docs/MODEL_CARD.md ("What was tried (region scorer)"), not the shipped one:
# better on unseen synthetic objects (recall 0.828 vs 0.791 at the threshold that leaves 75 % of absent-object
# prompts without a box; 0.780 vs 0.625 on shaded objects), not better on lmo-s2 dev (0.339 vs 0.355).
# Data: synthetic scenes whose object colours include dark, light and washed-out shades:
#   horyon synth --out data/loc-train-shades --scenes 500 --views-per-scene 4 --seed 21 --targets-per-scene 4 \
#     --distractors 4 10 --confusers 0.5 --shades 0.5 --pairs 10 --workers 2
# Use it with: horyon estimate ... --set localiser.scorer=runs/region-scorer-shades/region-scorer.safetensors \
#   --set localiser.min_region_confidence=0.1   (its threshold: absent-object prompts left without a box 0.71-0.80)
data: [data/loc-train-shades]
output_dir: runs/region-scorer-shades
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
model:
  image_size: 320
  cnn_strides: [8]
  hidden: 128
  geometry: true
  members: 8
