"""One Hydra entry per job (``conf/task/NAME.yaml`` names ``entry: deepcad_lit.tasks.NAME.run``).

Nothing imports this package: it is the top of the data flow.
"""
