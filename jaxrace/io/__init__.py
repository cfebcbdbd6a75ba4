"""Files: parameter exports, resumable training states, the atomic write, the lap CSV of a human race."""
