name: first_recent
