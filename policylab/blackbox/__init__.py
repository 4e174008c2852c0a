"""policylab.blackbox."""
