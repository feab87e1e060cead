"""The application: command line, demo, file outputs and figures. The core never imports it."""
