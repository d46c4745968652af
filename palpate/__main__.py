from palpate.cli import command_main

command_main()
