# One real env in this process (moprl.collectors.PlanningCollector on torchrl's Collector).
backend: single
num_workers: 1
sync: true
