"""Reading and writing: WRIVA site folders, WRIVA metadata JSON, WRIVA-CVGL predictions."""
