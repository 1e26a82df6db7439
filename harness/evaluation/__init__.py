"""Evaluation: episodes of a runner on a task (``evaluate.py``), the checkpoint-selection search
over validation evaluations (``select.py``) and the videos of episodes (``video.py``)."""
