# The largest config that trains to a useful result in about an hour on 2 CPU cores.
name: small
model:
  dim: 64
  queries: [4, 15, 15]
  cva_layers: 2
  heads: 4
  points: 4
  ffn_dim: 128
  levels: 2
  upsample: deconv
  backbone: cnn
  backbone_stride: 8
  det_queries: 24
  decoder_layers: 2
  dropout: 0.0
train:
  lr: 5.0e-4
  batch_size: 2
  steps: 3000
  log_every: 10
  ckpt_every: 100
