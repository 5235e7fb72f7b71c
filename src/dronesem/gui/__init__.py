"""The PyQt6 ground-station window (docs/architecture.md §11): ``dronesem gui``.

``worker`` reads the bus in a QThread and hands decoded batches to the
window by a signal; ``widgets`` paints the panels; ``window`` lays them out;
``api_client`` calls the status API for restart, hover and land.
"""
