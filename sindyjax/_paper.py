"""Former home of the paper experiment, now :mod:`sindyjax.quadcopter._experiment`.

The experiment is quadcopter code (the systems layer); this module keeps the old import path
(``from sindyjax._paper import run_paper_experiment``) working.
"""

from .quadcopter._experiment import PaperExperiment as PaperExperiment
from .quadcopter._experiment import run_paper_experiment as run_paper_experiment

__all__ = ["PaperExperiment", "run_paper_experiment"]
