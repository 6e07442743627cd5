"""`python -m flockctl`: the `flockctl` command."""

from flockctl.cli.main import main

if __name__ == "__main__":
    main()
