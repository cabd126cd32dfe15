# Local parallel jobs via joblib (pip install -e ".[sweep]"; in the dev extra):
#   python experiments/burgers_closed_loop.py -m hydra/launcher=local_processes rom.order=1,3,5
# loky reuses worker processes: every app seeds and sets dtype/threads at the start of a job.
defaults:
  - joblib

n_jobs: 2
backend: loky
