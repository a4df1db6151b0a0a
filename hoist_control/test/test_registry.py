"""The one list of controllers: names, labels and observers."""

import pytest

from hoist_control import registry
from hoist_control.registry import (BACKSTEPPING, CONTROLLERS, DISPLAY_NAMES, LABELS,
                                    OBSERVERS_USED, controller_spec)


def test_the_table_gives_every_derived_view():
    assert CONTROLLERS == ('none', 'pi', 'bc', 'tdo_bc', 'cdo_bc', 'mdobc')
    assert LABELS['tdo_bc'] == 'TDO-based BC' and LABELS['pi'] == 'PI'
    assert DISPLAY_NAMES['none'] == 'No controller'
    assert OBSERVERS_USED == {'none': (), 'pi': (), 'bc': (), 'tdo_bc': ('tdo',),
                              'cdo_bc': ('cdo',), 'mdobc': ('tdo', 'cdo')}
    assert BACKSTEPPING == ('bc', 'tdo_bc', 'cdo_bc', 'mdobc')


def test_an_unknown_controller_is_named_with_the_choices():
    with pytest.raises(ValueError, match="unknown controller 'lqr'; choose from none, pi"):
        controller_spec('lqr')
    assert registry.label('replayed') == 'replayed'
    assert registry.display_name('mdobc') == 'MDOBC'


def test_an_entry_with_an_unknown_observer_is_refused():
    with pytest.raises(ValueError, match='unknown observers'):
        registry.ControllerSpec('x', 'X', 'X', ('ekf',))


def test_the_users_of_the_table_read_it():
    from hoist_control import controllers

    assert controllers.CONTROLLERS is CONTROLLERS
    assert [controllers.mode_of(n) for n in CONTROLLERS] == list(range(len(CONTROLLERS)))
