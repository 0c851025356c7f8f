"""Helpers shared by the tests: builders of cases, references, runners of the official
implementations, fault injection. No test module imports another test module; they import these."""
