# No logger (logger=none).
