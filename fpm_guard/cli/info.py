"""``fpm-guard info``: a summary of the geometry."""

from fpm_guard.cli import common


def register(command):
    """Add ``info`` to the command line."""
    command('info', 'geometry summary').set_defaults(func=cmd_info)


def cmd_info(args, out):
    """Summary of the geometry."""
    mech = common.load_mechanism(args)
    info = mech.info()
    if args.json:
        out.write(common.json_line(info))
        return 0
    out.write(f'name                   {info["name"]}\n'
              f'mechanism type         {info["mechanism_type"]}\n'
              f'characteristic length  {info["characteristic_length"]:g} m\n'
              f'home position          {info["home"]["position"]}\n'
              f'home orientation       {info["home"]["orientation"]}\n'
              f'polynomial terms       {info["polynomial_terms"]}\n')
    return 0
