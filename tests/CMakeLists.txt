# Cross-component and end-to-end tests.
