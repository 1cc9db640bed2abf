"""CLI subcommands: thin wrappers that parse options, call the library, write outputs."""
