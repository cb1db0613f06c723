"""Built-in bushframe element plugins, one element per module.

Installed under the import name ``bushframe_plugins`` and registered through
the ``bushframe.elements`` entry-point group, exactly as a third-party
package registers its elements.
"""
