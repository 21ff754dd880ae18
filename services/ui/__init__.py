"""What a person sees: the web front shared by the human page and the live view, and the view."""
