# torchrl WandbLogger; offline by default (no account needed). Set mode=online to sync.
backend: wandb
project: moprl
mode: offline
