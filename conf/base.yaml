# Shared by every app: the schema, the default group options, and where runs are written.
defaults:
  - experiment_schema
  - system: pendulum
  - solver: thesis
  - rom: none
  - logger: tensorboard
  - _self_

seed: 0
dtype: float64
device: cpu
threads: 0

hydra:
  run:
    dir: outputs/${hydra.job.name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/${hydra.job.name}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.override_dirname}
