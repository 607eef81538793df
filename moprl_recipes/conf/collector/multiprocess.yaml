# One worker process per env on this machine (torchrl MultiSyncCollector, or MultiAsyncCollector
# with sync=false). One training "episode" is then one batch of num_workers real episodes.
backend: multiprocess
num_workers: 2
sync: true          # false: take the first num_workers episodes that finish; the rest go on collecting
