"""Runtime layer: process-level concerns, the 1 kHz loop, the streamer, the emulated arm."""
