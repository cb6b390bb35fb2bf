# driftctl comes next
