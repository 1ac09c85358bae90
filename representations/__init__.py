"""Scene representations behind one field interface (`representations.base`)."""
