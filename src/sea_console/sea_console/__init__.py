"""sea_console: watch and stop the stand from a browser, and open it live in Foxglove."""
