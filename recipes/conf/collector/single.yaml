# One real env in this process (torchrl Collector).
backend: single
