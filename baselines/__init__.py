"""Classical controllers for the cable robot as deterministic batched policies."""
