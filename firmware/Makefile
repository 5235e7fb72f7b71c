# Host tests of the firmware logic (filled in by the sensor-link work).
test:
	@echo "firmware: no host tests yet"
