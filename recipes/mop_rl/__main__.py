from recipes.mop_rl.main import main

main()
