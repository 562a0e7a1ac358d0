"""What the jobs share, one floor below ``tasks/`` (which imports it; it imports no task).

- :mod:`.registry`: the tasks by name (``conf/task/NAME.yaml``), so that a job which runs
  another job's whole run (the main job trains through ``task=train``) calls it by its name;
- :mod:`.stages`: a job's config for a stage run by another task's settings;
- :mod:`.command`: the command a user types (for the fixes a job prints), the user's overrides;
- :mod:`.processes`: one training process or several, and the check of the one-process jobs;
- :mod:`.data_check`: a data config that points at no data, refused with the fix;
- :mod:`.records`: what a run writes (``metrics.json``, JSON written atomically);
- :mod:`.training`: fit, test, resume, and the run's ``metrics.json``;
- :mod:`.selection`: which checkpoint a training keeps (``select=cd``);
- :mod:`.plots`: the training curves;
- :mod:`.tables`: the rows of the tables (ACC, CD, invalid %);
- :mod:`.evaluation`: result files scored by a protocol, and their report;
- :mod:`.reconstruction`: the autoencoder's checkpoint, a split reconstructed into result files;
- :mod:`.generation`: the latent GAN's checkpoint, models drawn, decoded and built;
- :mod:`.latents`: an autoencoder's latents of a split or of the training pool, cached;
- :mod:`.pc2cad`: the point-cloud encoder's checkpoint and its data.
"""
