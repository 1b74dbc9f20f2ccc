"""What a run leaves behind: the results store, provenance, JSON writers and statistics."""
