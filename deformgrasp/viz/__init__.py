"""Pictures of pipeline outputs for people (PNG files); the pipeline never reads them back."""
