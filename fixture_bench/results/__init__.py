"""Result files: the schema table with write / validate / load of every kind (``store``), their provenance
(``provenance``), and the markdown tables generated from them (``tables``)."""
