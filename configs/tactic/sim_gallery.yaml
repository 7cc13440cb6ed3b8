# The smallest study that draws every figure of docs/study.md's gallery, sized for 2 CPU
# cores (about 30 minutes): ResNet-18 and SARL x Concat, CLIP-R, CLIP-T + the vision-only
# baseline on TouchSqueeze, trained far too briefly to succeed. It shows what the pipeline
# writes, not how well touch helps (docs/sim.md's experiment measures that).
#
#   tactile-zoo study configs/tactic/sim_gallery.yaml --dry-run
#   tactile-zoo study configs/tactic/sim_gallery.yaml
#   tactile-zoo eval-report ../../runs/tactic_sim_gallery --out ../../runs/tactic_sim_gallery/report
output_dir: ../../runs/tactic_sim_gallery
seeds: [0]
vision_only: true

encoders:
  - {name: resnet18, pretrained: false, kwargs: {img_size: [64, 64]}}
  - name: sarl
    kwargs: {img_size: [64, 64]}
    pretrain: sarl
    pretrain_config: {steps: 300, batch_size: 16, closed_fraction: 0.95}

fusions: [concat, clip_r, clip_t]

tasks:
  - name: TouchSqueeze
    sim: TouchSqueeze
    record: {episodes: 10, camera_hw: [48, 64]}

run:
  device: auto
  checkpoint_every: 500

act:
  steps: 300
  batch_size: 8
  vision_pretrained: false            # no download needed
  num_background_frames: 10
  val_episodes: 2
  policy:
    chunk_size: 20
    dim_model: 64
    n_heads: 4
    dim_feedforward: 256
    n_encoder_layers: 2
    n_decoder_layers: 1
    temporal_ensemble_coeff: 0.1

clip:
  steps: 200
  batch_size: 8
  vision_pretrained: false
  min_stride: 10

evaluation: {episodes: 5, seed: 1000}
