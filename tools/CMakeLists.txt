# The mapfuse CLI client arrives with the streaming issue.
