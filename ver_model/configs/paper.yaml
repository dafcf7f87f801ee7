# The paper's sizes (§3.1 and "Implementation Details"): D = 768, 15 x 15 x 4 queries over
# [-6, 6]^2 x [-1.5, 2] m, 6 CVA layers, S = 6 points, M = 3 levels; AdamW lr 1e-4.
name: paper
model:
  dim: 768
  queries: [4, 15, 15]
  cva_layers: 6
  heads: 8
  points: 6
  ffn_dim: 1536
  levels: 3
  upsample: deconv
  backbone: cnn
  det_queries: 100
  decoder_layers: 6
train:
  lr: 1.0e-4
  batch_size: 8
  steps: 100000
