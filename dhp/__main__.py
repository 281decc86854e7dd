from dhp.app.cli import main

main()
