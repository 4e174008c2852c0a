"""policylab.bench."""
