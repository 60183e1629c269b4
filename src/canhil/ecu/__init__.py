"""The two ECUs (vehicle/HIL side and lateral controller) and the runtime that puts them on a clock and a bus."""
