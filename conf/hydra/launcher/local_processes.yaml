# Local parallel jobs, each in its own process (torch_ilqr's `isolated` launcher, installed
# with the package):
#   python experiments/burgers_closed_loop.py -m hydra/launcher=local_processes rom.order=1,3,5
# A job that raises or is killed (SIGKILL, SIGTERM, out of memory) fails alone; the others run
# on and keep their results (docs/sweeps.md).  hydra/launcher=joblib is the joblib launcher
# (the `sweep` extra): one killed worker aborts its whole sweep there.
defaults:
  - isolated

n_jobs: 2
