"""The experiment kit: everything a Hydra app needs beyond the core library.

The core (``torch_ilqr`` without this subpackage) never imports Hydra, OmegaConf or
TensorBoard; this kit does, and users' own Hydra apps may import it too.

config        structured-config schemas, one per conf group and one root schema per app
builders      config -> problems, solvers, ROM batches (``build_problem``, ``make_solver``,
              ``rom_batch``)
app           ``setup`` (seed, dtype, threads) and ``run_job`` (the ``@hydra.main`` body)
outputs       ``Outputs``: results.json, figures, TensorBoard writer, hparams
tensorboard   ``TensorBoardLogger`` (the solver's logger protocol for a SummaryWriter)
tables        markdown cells and tables of the reports
summarize     a multirun sweep -> CSV, markdown table and plot
burgers, lowdim, controllers, feedback, robustness, coarse_to_fine, reproduction
              the experiments of the thesis and beyond, as ``run(cfg, out_dir)`` functions
scaling/      the scaling study: measure (child process), runner (subprocess), fitting,
              report, app
"""
