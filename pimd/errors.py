"""Errors that carry one line for the user: what, where, which value."""


class PimdError(Exception):
    """Bad input the user can fix. CLIs print str(err) on one line and exit 2."""


class ConfigError(PimdError):
    pass


class ContractError(PimdError):
    pass
