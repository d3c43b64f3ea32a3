"""Launch files, scenario parameter files and the hpf-mission command that runs all nodes together."""
