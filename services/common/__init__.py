"""Math shared by several services: the master-slave coupling (11)-(13) and vector limits."""
