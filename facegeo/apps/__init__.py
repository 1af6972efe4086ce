"""Applications: thin compositions of the stages (photo component transfer, ...)."""
