# For tests: a training step in seconds.
name: tiny
model:
  dim: 16
  queries: [4, 15, 15]
  cva_layers: 1
  heads: 2
  points: 2
  ffn_dim: 32
  levels: 1
  upsample: deconv
  backbone: cnn
  backbone_stride: 8
  det_queries: 8
  decoder_layers: 1
  dropout: 0.0
train:
  lr: 1.0e-3
  batch_size: 1
  steps: 20
  log_every: 5
  ckpt_every: 10
