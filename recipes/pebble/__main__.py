from recipes.pebble.main import main

main()
