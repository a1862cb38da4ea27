"""What the tests share that is not a test: the headless-browser driver and photo-like synthetic captures."""
