# No callbacks (callbacks=none).
