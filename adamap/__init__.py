"""adamap: real-time cooperative perception at the edge."""
