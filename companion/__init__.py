"""What runs on the drone's companion computer: MAVLink link, capture, localizer loop."""
