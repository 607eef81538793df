# torch.distributed workers (torchrl DistributedCollector, gloo backend). launcher=mp starts them
# on this machine; launcher=submitit submits one Slurm job per worker (see docs/distributed.md).
backend: distributed
num_workers: 2
sync: true
launcher: mp        # mp | submitit | submitit_delayed
tcp_port: null      # null: $TCP_PORT or 10003
slurm: {}           # submitit's Slurm parameters for launcher=submitit, e.g. {timeout_min: 60, slurm_partition: cpu}
