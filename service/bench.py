"""``tpvp service-bench`` (filled in below)."""


def add_arguments(parser):
    return parser


def run(args):
    return 0
