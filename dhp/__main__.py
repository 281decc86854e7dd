from dhp.cli import main

main()
