"""The stationary reference barometer: removes weather from the vehicle's barometer."""
