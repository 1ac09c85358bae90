"""One module per CLI verb (see `openhype.cli`)."""
