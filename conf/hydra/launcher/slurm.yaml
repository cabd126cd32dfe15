# SLURM via submitit (pip install -e ".[slurm]"):
#   python experiments/burgers_closed_loop.py -m hydra/launcher=slurm \
#       hydra.launcher.partition=<yours> rom.method=bt,lqgbt rom.order=1,3,5
# Each job runs in its own process (no worker reuse); results land in the sweep dir as usual.
# Unlike local_processes, one killed or failed job makes the sweep command itself fail (submitit
# raises while collecting that job's result): the other jobs keep their results, `resume=true`
# reruns only the missing ones, and experiments/summarize.py counts them (tested with these
# settings through hydra/launcher=submitit_local, tests/experiment/test_sweeps.py).
defaults:
  - submitit_slurm

timeout_min: 60
cpus_per_task: 2
mem_gb: 8
nodes: 1
tasks_per_node: 1
array_parallelism: 64
setup:
  - export OMP_NUM_THREADS=2
