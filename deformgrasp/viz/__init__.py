"""Pictures of pipeline outputs for people (PNG files); nothing here is read back by the pipeline."""
