"""The PETSc layer every solve shares: start-up and the options database (:mod:`.runtime`), dense
blocks against sparse matrices and MUMPS (:mod:`.blocks`), the left null vectors next to empty
columns (:mod:`.local_null`), and sigma_max to a checked bound (:mod:`.sigma_max`)."""
