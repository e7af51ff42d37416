"""Built-in plugin ``bimanual``: a RoboDojo-like pair of 6-DoF ViperX 300s arms in MuJoCo.

Eight tasks, two per category (Open, Memory, Precision, Long-Horizon), each with seeded layouts,
staged scoring and a scripted privileged expert. The arm and table assets come from the gym-aloha
wheel, which is located on disk and never imported.
"""
