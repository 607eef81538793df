# wandb sweep over the MoP-RL recipe on Maze-LowDim (needs a wandb server/account):
#   wandb sweep moprl_recipes/sweeps/mop_rl_maze.yaml && wandb agent <entity/project/sweep_id>
# Without a server, run the same grid with hydra locally:
#   python -m moprl_recipes.mop_rl -m seed=0,1,2 query.strategy=info_gain,disagreement,random
program: moprl_recipes/mop_rl/main.py
project: moprl
method: grid
metric:
  name: eval/success_rate
  goal: maximize
parameters:
  seed:
    values: [0, 1, 2]
  query.strategy:
    values: [info_gain, disagreement, random]
  train.max_queries:
    values: [30, 60]
  reward.rnd.weight:
    values: [0.0, 0.1]
  logger.mode:
    value: online
command:
  - ${env}
  - python
  - -m
  - moprl_recipes.mop_rl
  - ${args_no_hyphens}
