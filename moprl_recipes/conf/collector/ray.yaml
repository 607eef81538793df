# One Ray actor per env (torchrl RayCollector). Needs the ray extra: pip install "moprl[ray]".
backend: ray
num_workers: 2
sync: true
ray:
  address: null     # null: start a local Ray with num_cpus; "auto" or "ray://host:10001": join a running cluster
  num_cpus: ${..num_workers}   # CPUs of the local Ray (ignored with an address)
  worker_cpus: 1    # resources of each collector actor
  worker_gpus: 0
  worker_memory_gb: 1.0
