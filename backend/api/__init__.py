"""The HTTP layer: dependencies, error handling and one router module per resource."""
