"""What the workflows' results become for a reader: paper-style figures, the rerun recording, the HTML report."""
