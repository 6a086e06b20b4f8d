from hmpzoo.cli.app import main

main()
