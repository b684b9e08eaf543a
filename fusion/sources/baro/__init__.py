"""The vehicle's barometer as a height measurement."""
