from activeteleop.cli import main

main()
