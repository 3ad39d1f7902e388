"""``heli``, the command line: thin Typer commands over the functions of the other stages."""
