"""What a run is asked to be: schema, YAML reader, integration table, pre-run checks."""
