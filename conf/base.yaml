# Shared by every app: the default group options and where runs are written. Each app's config
# names its own schema first (torch_ilqr.experiment.config.APP_SCHEMAS).
defaults:
  - system: pendulum
  - solver: thesis
  - rom: none
  - logger: tensorboard
  - _self_

seed: 0
dtype: float64
threads: 1  # intra-op threads per job (0: library default); see docs/time_parallel.md
resume: false   # true: skip every job whose results.json says it finished

hydra:
  run:
    dir: outputs/${hydra.job.name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/${hydra.job.name}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.override_dirname}
  job:
    config:
      override_dirname:
        exclude_keys: [resume]   # a resumed sweep finds its jobs' folders
