"""torch_ilqr's Hydra launcher plugin: ``hydra/launcher=isolated`` (see isolated_launcher)."""
