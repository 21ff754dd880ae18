"""Agent services: one mind per process (``service``), its side of the bus (``port``), and a person in an
agent's place (``human``) with their page (``person_page``)."""
