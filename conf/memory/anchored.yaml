name: anchored
