from moprl_recipes.pebble.main import main

main()
