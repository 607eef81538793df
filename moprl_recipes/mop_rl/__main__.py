from moprl_recipes.mop_rl.main import main

main()
